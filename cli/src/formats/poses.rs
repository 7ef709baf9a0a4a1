//! Pose files: CSV with the header `x,y,yaw` (metres, radians), one pose per row.

use std::path::Path;

use hrmap_core::Pose2;

use crate::error::{CliError, Result};

/// Parses pose CSV text; every row is validated (finite, in range).
pub fn parse_poses(path: &Path, text: &str) -> Result<Vec<Pose2>> {
    let bad = |line: usize, reason: String| CliError::BadFile {
        path: path.display().to_string(),
        reason: format!("line {line}: {reason}"),
    };
    // A UTF-8 byte-order mark and quoted fields, as spreadsheets write them, are accepted.
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let field = |f: &str| f.trim().trim_matches('"').trim().to_owned();
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines
        .next()
        .ok_or_else(|| bad(1, "empty file; expected the header 'x,y,yaw'".into()))?;
    let cols: Vec<String> = header.split(',').map(field).collect();
    let find = |name: &str| {
        cols.iter().position(|c| *c == name).ok_or_else(|| {
            bad(
                1,
                format!("header '{header}' has no column '{name}' (expected 'x,y,yaw')"),
            )
        })
    };
    let (ix, iy, iyaw) = (find("x")?, find("y")?, find("yaw")?);
    lines
        .map(|(n, line)| {
            let fields: Vec<String> = line.split(',').map(field).collect();
            if fields.len() != cols.len() {
                return Err(bad(
                    n + 1,
                    format!("{} fields, header has {}", fields.len(), cols.len()),
                ));
            }
            let num = |i: usize| {
                fields[i]
                    .parse::<f64>()
                    .map_err(|_| bad(n + 1, format!("'{}' is not a number", fields[i])))
            };
            Pose2::new(num(ix)?, num(iy)?, num(iyaw)?).map_err(|e| bad(n + 1, e.to_string()))
        })
        .collect()
}

/// Reads a pose CSV file.
pub fn read_poses(path: &Path) -> Result<Vec<Pose2>> {
    let text = crate::error::read_text(path)?;
    parse_poses(path, &text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_validates() {
        let p = Path::new("p.csv");
        let poses = parse_poses(p, "x,y,yaw\n1.5,-2,0.25\n\n-3e2,4,-1\n").unwrap();
        assert_eq!(poses.len(), 2);
        assert_eq!(poses[1].x_m, -300.0);
        let reordered = parse_poses(p, "yaw,x,y\n0.5,1,2\n").unwrap();
        assert_eq!((reordered[0].x_m, reordered[0].yaw_rad), (1.0, 0.5));
        assert!(parse_poses(p, "").is_err());
        assert!(parse_poses(p, "a,b,c\n1,2,3\n").is_err());
        assert!(parse_poses(p, "x,y,yaw\n1,2\n").is_err());
        assert!(parse_poses(p, "x,y,yaw\n1,nan,0\n").is_err());
        assert!(parse_poses(p, "x,y,yaw\n1,abc,0\n").is_err());
        let excel = parse_poses(p, "\u{feff}\"x\",\"y\",\"yaw\"\r\n\"1.5\",2,3\r\n").unwrap();
        assert_eq!(
            (excel[0].x_m, excel[0].y_m, excel[0].yaw_rad),
            (1.5, 2.0, 3.0)
        );
    }
}
