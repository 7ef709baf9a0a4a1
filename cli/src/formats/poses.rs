//! Pose files: CSV with the header `x,y,yaw` (metres, radians; or `x_m,y_m,yaw_rad`, as a
//! rendered data set's `poses.csv` names them), one pose per row.

use std::path::Path;

use hrmap_core::Pose2;

use crate::error::{CliError, Result};

/// Parses pose CSV text (by `csv`); every row is validated (finite, in range). Columns are
/// found by name in any order; a UTF-8 byte-order mark, quoted fields, CRLF line ends, blank
/// lines and spaces around fields, as spreadsheets write them, are accepted.
pub fn parse_poses(path: &Path, text: &str) -> Result<Vec<Pose2>> {
    let bad = |line: u64, reason: String| CliError::BadFile {
        path: path.display().to_string(),
        reason: format!("line {line}: {reason}"),
    };
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .flexible(true)
        .from_reader(text.as_bytes());
    let header_err = |e: csv::Error| bad(1, e.to_string());
    let cols = reader.headers().map_err(header_err)?.clone();
    if cols.is_empty() {
        return Err(bad(1, "empty file; expected the header 'x,y,yaw'".into()));
    }
    // `x_m,y_m,yaw_rad` too: the columns of a rendered data set's poses.csv.
    let find = |name: &str| {
        let unit = match name {
            "yaw" => "yaw_rad",
            "x" => "x_m",
            _ => "y_m",
        };
        cols.iter()
            .position(|c| c == name || c == unit)
            .ok_or_else(|| {
                let header = cols.iter().collect::<Vec<_>>().join(",");
                bad(
                    1,
                    format!("header '{header}' has no column '{name}' (expected 'x,y,yaw')"),
                )
            })
    };
    let (ix, iy, iyaw) = (find("x")?, find("y")?, find("yaw")?);
    // The 1-based line a record starts on, counted from its byte offset (csv's own line
    // count skips blank lines; its offset points before the blank lines it skipped). It scans
    // the text up to the record, so it is computed only for an error.
    let line_of = |p: &csv::Position| {
        let mut at = usize::try_from(p.byte()).map_or(text.len(), |b| b.min(text.len()));
        while matches!(text.as_bytes().get(at), Some(b'\n' | b'\r')) {
            at += 1;
        }
        1 + text.as_bytes()[..at]
            .iter()
            .filter(|&&b| b == b'\n')
            .count() as u64
    };
    reader
        .records()
        .map(|record| {
            let record = record.map_err(|e| bad(e.position().map_or(0, line_of), e.to_string()))?;
            let at_record = |reason: String| bad(record.position().map_or(0, line_of), reason);
            if record.len() != cols.len() {
                return Err(at_record(format!(
                    "{} fields, header has {}",
                    record.len(),
                    cols.len()
                )));
            }
            let num = |i: usize| {
                record[i]
                    .parse::<f64>()
                    .map_err(|_| at_record(format!("'{}' is not a number", &record[i])))
            };
            Pose2::new(num(ix)?, num(iy)?, num(iyaw)?).map_err(|e| at_record(e.to_string()))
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
    fn a_rendered_data_sets_columns_are_read() {
        let text = "timestamp_ns,x_m,y_m,yaw_rad\n100,1.5,-2,0.25\n";
        let p = parse_poses(Path::new("poses.csv"), text).unwrap();
        assert_eq!(p, vec![Pose2::new(1.5, -2.0, 0.25).unwrap()]);
    }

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
        // Errors name the line (blank lines count as lines).
        let e = parse_poses(p, "x,y,yaw\n1,2,0\n\n1,abc,0\n").unwrap_err();
        assert!(
            e.to_string().contains("line 4: 'abc' is not a number"),
            "{e}"
        );
        let excel = parse_poses(p, "\u{feff}\"x\",\"y\",\"yaw\"\r\n\"1.5\",2,3\r\n").unwrap();
        assert_eq!(
            (excel[0].x_m, excel[0].y_m, excel[0].yaw_rad),
            (1.5, 2.0, 3.0)
        );
    }
}
