//! Recorded image sequences for offline replay: a directory with `index.csv` (columns
//! `camera,seq,timestamp_us,file`, file relative to the directory) and the frames as PNG or PGM.
//! This is also what `fisheye-mocap-sitl record` writes.

use std::path::{Path, PathBuf};

/// One indexed frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IndexEntry {
    pub camera: u32,
    pub seq: u64,
    pub timestamp_us: u64,
    pub file: PathBuf,
}

/// Why an index could not be read.
#[derive(Debug, thiserror::Error)]
pub enum IndexError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{line}: {message}")]
    Line {
        path: PathBuf,
        line: usize,
        message: String,
    },
}

/// Reads `DIR/index.csv`, sorted by capture time.
pub fn read_index(dir: &Path) -> Result<Vec<IndexEntry>, IndexError> {
    let path = dir.join("index.csv");
    let text = std::fs::read_to_string(&path).map_err(|source| IndexError::Read {
        path: path.clone(),
        source,
    })?;
    parse_index(&text, dir, &path)
}

/// Parses the text of an index file `path` whose frames lie relative to `dir`.
pub fn parse_index(text: &str, dir: &Path, path: &Path) -> Result<Vec<IndexEntry>, IndexError> {
    let path = path.to_path_buf();
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let t = line.trim();
        if t.is_empty() || t.starts_with('#') || (i == 0 && t.starts_with("camera")) {
            continue;
        }
        let bad = |message: String| IndexError::Line {
            path: path.clone(),
            line: line_no,
            message,
        };
        let f: Vec<&str> = t.split(',').map(str::trim).collect();
        if f.len() != 4 {
            return Err(bad(format!(
                "expected 4 columns camera,seq,timestamp_us,file, found {}",
                f.len()
            )));
        }
        let camera = f[0]
            .parse()
            .map_err(|_| bad(format!("camera `{}` is not a number", f[0])))?;
        let seq = f[1]
            .parse()
            .map_err(|_| bad(format!("seq `{}` is not a number", f[1])))?;
        let timestamp_us = f[2]
            .parse()
            .map_err(|_| bad(format!("timestamp_us `{}` is not a number", f[2])))?;
        if f[3].is_empty() {
            return Err(bad("file is empty".into()));
        }
        out.push(IndexEntry {
            camera,
            seq,
            timestamp_us,
            file: dir.join(f[3]),
        });
    }
    out.sort_by_key(|e| (e.timestamp_us, e.camera));
    Ok(out)
}

/// Writes an index (for recorders).
pub fn write_index(dir: &Path, entries: &[IndexEntry]) -> std::io::Result<()> {
    let mut s = String::from("camera,seq,timestamp_us,file\n");
    for e in entries {
        let rel = e.file.strip_prefix(dir).unwrap_or(&e.file);
        s.push_str(&format!(
            "{},{},{},{}\n",
            e.camera,
            e.seq,
            e.timestamp_us,
            rel.display()
        ));
    }
    std::fs::write(dir.join("index.csv"), s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_round_trips_and_bad_lines_are_named() {
        let dir = std::env::temp_dir().join(format!("fm-index-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = vec![
            IndexEntry {
                camera: 1,
                seq: 0,
                timestamp_us: 20,
                file: dir.join("b.png"),
            },
            IndexEntry {
                camera: 0,
                seq: 0,
                timestamp_us: 10,
                file: dir.join("a.png"),
            },
        ];
        write_index(&dir, &e).unwrap();
        let back = read_index(&dir).unwrap();
        assert_eq!(back[0], e[1]);
        assert_eq!(back[1], e[0]);
        std::fs::write(
            dir.join("index.csv"),
            "camera,seq,timestamp_us,file\n0,1,abc,x.png\n",
        )
        .unwrap();
        let err = read_index(&dir).unwrap_err().to_string();
        assert!(
            err.contains("index.csv:2") && err.contains("timestamp_us"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
