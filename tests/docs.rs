//! The documentation as a newcomer meets it: the README stays a front door (at most 200 lines)
//! and every relative link in README.md, docs/, scripts/README.md and model/README.md points to
//! a file that exists.

use std::path::{Path, PathBuf};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The Markdown files whose links are checked.
fn documents() -> Vec<PathBuf> {
    let mut files = vec![
        root().join("README.md"),
        root().join("scripts/README.md"),
        root().join("model/README.md"),
        root().join("tests/data/README.md"),
    ];
    for e in std::fs::read_dir(root().join("docs")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "md") {
            files.push(p);
        }
    }
    files
}

/// The targets of the inline links of a Markdown text (`[text]` then the target in
/// parentheses), outside code blocks and code spans.
fn links(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut in_code = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            in_code = !in_code;
            continue;
        }
        if in_code {
            continue;
        }
        // Inline code spans (`a](b)`) hold no links.
        let prose: String = line
            .split('`')
            .enumerate()
            .filter(|(i, _)| i % 2 == 0)
            .map(|(_, part)| part)
            .collect::<Vec<_>>()
            .join(" ");
        let mut rest = prose.as_str();
        while let Some(i) = rest.find("](") {
            let after = &rest[i + 2..];
            let Some(end) = after.find(')') else { break };
            out.push(after[..end].to_owned());
            rest = &after[end..];
        }
    }
    out
}

#[test]
fn the_readme_is_a_front_door() {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let lines = readme.lines().count();
    assert!(lines <= 200, "README.md has {lines} lines (at most 200)");
    for section in [
        "## Two commands",
        "## A five-minute tour",
        "## A fast test loop",
        "## Layout",
    ] {
        assert!(readme.contains(section), "README.md lacks {section:?}");
    }
}

#[test]
fn every_relative_link_points_to_a_file_that_exists() {
    let docs = documents();
    assert!(docs.len() > 5, "{docs:?}");
    let mut checked = 0;
    let mut broken = Vec::new();
    for doc in &docs {
        let text =
            std::fs::read_to_string(doc).unwrap_or_else(|e| panic!("{}: {e}", doc.display()));
        for target in links(&text) {
            if target.contains("://") || target.starts_with('#') || target.starts_with("mailto:") {
                continue;
            }
            let path = target.split('#').next().unwrap();
            let resolved = doc.parent().unwrap().join(path);
            checked += 1;
            if !resolved.exists() {
                broken.push(format!("{}: {target}", doc.display()));
            }
        }
    }
    assert!(checked > 20, "only {checked} links found");
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}

#[test]
fn links_are_found_outside_code_blocks_only() {
    let text = "see [a](x.md) and [b](y.md#z), not `f[i](v)`\n```sh\n[c](nope.md)\n```\n";
    assert_eq!(links(text), ["x.md", "y.md#z"]);
}

/// The names `client/src/lib.rs` makes public at the crate's top: its `pub mod`s and what its
/// top-level `pub use`s bring in (the front page of `cargo doc -p hrmap-client`).
fn client_top_level() -> Vec<String> {
    let lib = std::fs::read_to_string(root().join("client/src/lib.rs")).unwrap();
    let mut names = Vec::new();
    let mut pending = String::new();
    for line in lib.lines() {
        if !pending.is_empty() || line.starts_with("pub use ") {
            pending.push_str(line);
            if !line.trim_end().ends_with(';') {
                continue;
            }
            let body = pending.trim_start_matches("pub use ").trim_end_matches(';');
            let list = match body.split_once('{') {
                Some((_, inner)) => inner.trim_end_matches('}').to_owned(),
                None => body.rsplit("::").next().unwrap().to_owned(),
            };
            names.extend(
                list.split(',')
                    .map(str::trim)
                    .filter(|n| !n.is_empty())
                    .map(String::from),
            );
            pending.clear();
        } else if let Some(rest) = line.strip_prefix("pub mod ") {
            names.push(rest.trim_end_matches([';', ' ', '{']).to_owned());
        }
    }
    names
}

#[test]
fn the_vehicle_library_shows_the_drive_path_at_its_top() {
    let names = client_top_level();
    assert!(!names.is_empty());
    for needed in [
        "Vehicle",
        "DriveConfig",
        "Perception",
        "MapConnection",
        "ClientError",
        "onnx",
    ] {
        assert!(
            names.iter().any(|n| n == needed),
            "{needed} not at the top: {names:?}"
        );
    }
    assert!(
        names.len() <= 12,
        "{} names at the top: {names:?}",
        names.len()
    );
}
