//! Where each setting comes from: [`load`] lays a TOML file under the flags and environment
//! variables clap already read (flag > environment > file > default), and the printing of an
//! effective configuration with its secrets redacted (`hrmap-server config`).

use std::ffi::OsString;
use std::path::Path;

use clap::parser::ValueSource;
use clap::{ArgAction, CommandFactory, FromArgMatches};

use super::Config;
use crate::{Result, ServerError};

fn invalid(message: String) -> ServerError {
    ServerError::Config(message)
}

/// `parsed` (what clap made of `matches`: the flags and environment variables of a command
/// built from [`Config`]'s arguments, as the binary's `serve` and `config` are) over the TOML
/// file `file`: each key of the file is a setting's flag name without its dashes
/// (`max-batch = 512`), and is used only where neither the flag nor its variable was given.
/// A missing or unreadable file, a key no setting has, or a value its setting does not take
/// is refused, naming the file and the key.
pub fn load(parsed: Config, matches: &clap::ArgMatches, file: Option<&Path>) -> Result<Config> {
    let Some(file) = file else {
        return Ok(parsed);
    };
    let text = std::fs::read_to_string(file)
        .map_err(|e| invalid(format!("configuration file {}: {e}", file.display())))?;
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        invalid(format!(
            "configuration file {}: not TOML: {}",
            file.display(),
            e.message()
        ))
    })?;
    let command = Config::command();
    // The arguments of a second parse: the file's keys that neither a flag nor a variable set,
    // then every flag as given (variables are read again by the parse itself).
    let mut argv: Vec<OsString> = Vec::new();
    for (key, value) in &table {
        let in_file = |reason: String| {
            invalid(format!(
                "configuration file {}: key `{key}`: {reason}",
                file.display()
            ))
        };
        let arg = command
            .get_arguments()
            .find(|a| a.get_long() == Some(key.as_str()))
            .ok_or_else(|| in_file("no such setting (keys are the flags of `hrmap-server serve --help` without their dashes)".into()))?;
        let id = arg.get_id().as_str();
        if matches!(
            matches.value_source(id),
            Some(ValueSource::CommandLine | ValueSource::EnvVariable)
        ) {
            continue;
        }
        let text = match value {
            toml::Value::String(s) => s.clone(),
            toml::Value::Integer(i) => i.to_string(),
            toml::Value::Float(f) => f.to_string(),
            toml::Value::Boolean(b) => b.to_string(),
            other => {
                return Err(in_file(format!(
                    "a {} is not a setting's value",
                    other.type_str()
                )))
            }
        };
        if matches!(arg.get_action(), ArgAction::SetTrue) {
            match value {
                toml::Value::Boolean(true) => argv.push(format!("--{key}").into()),
                toml::Value::Boolean(false) => {}
                _ => return Err(in_file(format!("expected true or false, got {text}"))),
            }
            continue;
        }
        // The setting's own parser alone, so that a refusal names the file's key.
        clap::Command::new("file")
            .no_binary_name(true)
            .arg(
                clap::Arg::new("value")
                    .long("value")
                    .value_name("VALUE")
                    .value_parser(arg.get_value_parser().clone()),
            )
            .try_get_matches_from([format!("--value={text}")])
            .map_err(|e| {
                in_file(first_line(&e.to_string()).replace(" for '--value <VALUE>'", ""))
            })?;
        argv.push(format!("--{key}={text}").into());
    }
    for arg in command.get_arguments() {
        let id = arg.get_id().as_str();
        if matches.value_source(id) != Some(ValueSource::CommandLine) {
            continue;
        }
        let long = arg.get_long().expect("every setting is a long flag");
        if matches!(arg.get_action(), ArgAction::SetTrue) {
            argv.push(format!("--{long}").into());
            continue;
        }
        for raw in matches.get_raw(id).into_iter().flatten() {
            let mut flag = OsString::from(format!("--{long}="));
            flag.push(raw);
            argv.push(flag);
        }
    }
    let merged = command.try_get_matches_from(argv).map_err(|e| {
        invalid(format!(
            "configuration file {}: {}",
            file.display(),
            first_line(&e.to_string())
        ))
    })?;
    Config::from_arg_matches(&merged).map_err(|e| invalid(e.to_string()))
}

/// clap's message without its usage lines.
fn first_line(message: &str) -> String {
    message
        .lines()
        .next()
        .unwrap_or_default()
        .trim_start_matches("error: ")
        .to_owned()
}

/// A database URL with its password, if any, replaced by `***`.
pub fn redacted_url(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_owned();
    };
    let (authority, path) = rest.split_at(rest.find('/').unwrap_or(rest.len()));
    match authority.rsplit_once('@') {
        Some((userinfo, host)) => match userinfo.split_once(':') {
            Some((user, _password)) => format!("{scheme}://{user}:***@{host}{path}"),
            None => url.to_owned(),
        },
        None => url.to_owned(),
    }
}

/// Serializes the database URL redacted: a printed configuration carries no password.
pub(super) fn serialize_url<S: serde::Serializer>(
    url: &str,
    serializer: S,
) -> std::result::Result<S::Ok, S::Error> {
    serializer.serialize_str(&redacted_url(url))
}

impl Config {
    /// The configuration as a `--config` file would write it (every setting that has a value;
    /// the database password redacted), and, as comments, what this host gives an unset
    /// `tile-memory-mb` and `compact-rate`.
    pub fn to_toml(&self) -> String {
        let mut text = toml::to_string(self).expect("every setting serializes");
        if self.tile_memory_mb.is_none() {
            text.push_str(&format!(
                "# tile-memory-mb is unset: {} on this host (a quarter of its memory, or of the \
                 cgroup's limit where lower; at least 64)\n",
                self.tile_memory_mb_or_default()
            ));
        }
        if self.compact_rate.is_none() {
            text.push_str(&format!(
                "# compact-rate is unset: {} on this host (2,000,000 a second per core)\n",
                self.compact_rate_or_default()
            ));
        }
        text
    }
}

#[cfg(test)]
mod tests {
    use super::redacted_url;

    #[test]
    fn passwords_are_redacted_and_nothing_else() {
        assert_eq!(
            redacted_url("postgres://hrmap:s3cret@db:5432/hrmap"),
            "postgres://hrmap:***@db:5432/hrmap"
        );
        assert_eq!(
            redacted_url("postgres://hrmap@db:5432/hrmap"),
            "postgres://hrmap@db:5432/hrmap"
        );
        assert_eq!(redacted_url("sqlite://a@b:c.db"), "sqlite://a@b:c.db");
        assert_eq!(redacted_url("sqlite://hrmap.db"), "sqlite://hrmap.db");
    }
}
