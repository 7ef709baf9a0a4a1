//! `hrmap map create|list|get`: managing maps and printing them.

use hrmap_core::{Policy, PolicyKind};

use crate::args::{MapCommand, PolicyArg};
use crate::run::connect;

/// Runs one `hrmap map` subcommand.
pub async fn run(command: MapCommand) -> anyhow::Result<()> {
    match command {
        MapCommand::Create {
            server,
            name,
            policy,
            s_plus,
            s_minus,
            s_th,
            initial,
        } => {
            let kind = match policy {
                PolicyArg::Paper => PolicyKind::Paper,
                PolicyArg::Hrmapnet => PolicyKind::Hrmapnet,
            };
            let mut p = Policy::default_for(kind);
            p.params.s_plus = s_plus.unwrap_or(p.params.s_plus);
            p.params.s_minus = s_minus.unwrap_or(p.params.s_minus);
            p.params.s_th = s_th.unwrap_or(p.params.s_th);
            p.params.initial = initial.unwrap_or(p.params.initial);
            p.validate_for_new_map()?;
            let info = connect(&server).await?.create_map(&name, &p).await?;
            println!(
                "created map '{}' with policy {}",
                info.name,
                describe(&info.policy)
            );
        }
        MapCommand::List { server } => {
            for m in connect(&server).await?.list_maps().await? {
                if let Some(reason) = &m.quarantined {
                    println!("{}\tquarantined: {reason}", m.name);
                    continue;
                }
                println!(
                    "{}\t{}\tuploads={}\ttiles={}",
                    m.name,
                    describe(&m.policy),
                    m.uploads,
                    m.tiles
                );
            }
        }
        MapCommand::Get { server, name } => {
            let m = connect(&server).await?.get_map(&name).await?;
            println!(
                "{}\t{}\tuploads={}\ttiles={}\tlast_seq={}",
                m.name,
                describe(&m.policy),
                m.uploads,
                m.tiles,
                m.last_seq
            );
        }
    }
    Ok(())
}

fn describe(p: &Policy) -> String {
    let q = &p.params;
    format!(
        "{} (initial={} s_plus={} s_minus={} s_th={} v_min={} v_max={})",
        p.kind.as_str(),
        q.initial,
        q.s_plus,
        q.s_minus,
        q.s_th,
        q.v_min,
        q.v_max
    )
}
