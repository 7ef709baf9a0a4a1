//! Vectorized elements as JSON files: `{"elements": [{"class": "divider" | "ped_crossing" |
//! "boundary", "points": [[x, y], ...]}]}` in ego metres (x forward, y left). Other keys are
//! ignored; a wrong class, a point that is not two numbers, fewer than two points or a
//! non-finite or far coordinate is an error naming the element.

use std::path::Path;

use hrmap_core::{ElementClass, MapElement};
use serde::Deserialize;

use crate::error::{CliError, Result};

#[derive(Deserialize)]
struct VectorsFile {
    elements: Vec<ElementJson>,
}

#[derive(Deserialize)]
struct ElementJson {
    class: String,
    points: Vec<[f64; 2]>,
}

/// Parses the JSON text of a vectors file (`path` names it in errors).
pub fn parse_vectors(path: &Path, text: &str) -> Result<Vec<MapElement>> {
    let bad = |reason: String| CliError::BadFile {
        path: path.display().to_string(),
        reason,
    };
    let file: VectorsFile = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
    file.elements
        .into_iter()
        .enumerate()
        .map(|(i, e)| {
            let class = ElementClass::from_name(&e.class)
                .map_err(|err| bad(format!("element {i}: {err}")))?;
            let element = MapElement::new(class, e.points);
            element
                .validate()
                .map_err(|err| bad(format!("element {i}: {err}")))?;
            Ok(element)
        })
        .collect()
}

/// Reads and parses a vectors file.
pub fn read_vectors(path: &Path) -> Result<Vec<MapElement>> {
    let text = crate::error::read_text(path)?;
    parse_vectors(path, &text)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Vec<MapElement>> {
        parse_vectors(Path::new("v.json"), text)
    }

    #[test]
    fn parses_elements_and_ignores_other_keys() {
        let v = parse(
            r#"{"frame": 3, "elements": [
                {"class": "divider", "points": [[0, 1.5], [10, 1.5]], "score": 0.9},
                {"class": "ped_crossing", "points": [[5, -2], [8, -2], [8, 2]]}]}"#,
        )
        .unwrap();
        assert_eq!(v.len(), 2);
        assert_eq!(v[0].class, ElementClass::Divider);
        assert_eq!(v[1].points_ego_m[2], [8.0, 2.0]);
        assert!(parse(r#"{"elements": []}"#).unwrap().is_empty());
    }

    #[test]
    fn bad_files_name_the_problem() {
        let cases = [
            (
                r#"{"elements": [{"class": "lane", "points": [[0,0],[1,1]]}]}"#,
                "element 0: invalid map element: unknown class 'lane'",
            ),
            (
                r#"{"elements": [{"class": "divider", "points": [[0,0]]}]}"#,
                "at least 2 points",
            ),
            (
                r#"{"elements": [{"class": "divider", "points": [[0,0,0],[1,1]]}]}"#,
                "trailing",
            ),
            (
                r#"{"elements": [{"class": "divider", "points": [[0,0],[1,1e7]]}]}"#,
                "beyond",
            ),
            (r#"{"elems": []}"#, "missing field `elements`"),
            ("not json", "expected"),
        ];
        for (text, want) in cases {
            let err = parse(text).unwrap_err().to_string();
            assert!(
                err.starts_with("v.json: ") && err.contains(want),
                "{text}: {err}"
            );
        }
    }
}
