//! `hrmap`: the HRMap command line (maps, uploads, local priors, rasterizing, regions, replays,
//! inference). The arguments are in `args`, what each command does in `run` (on top of
//! `hrmap_cli`'s library functions).

mod args;
mod loadtest_args;
mod map_cmd;
mod replay_args;
mod run;

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = args::Cli::parse();
    let runtime = match tokio::runtime::Runtime::new() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    match runtime.block_on(run::run(cli)) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
