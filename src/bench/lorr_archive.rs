//! What the LoRR Benchmark-Archive says about an instance besides the instance itself:
//! how many steps it runs and the best-known number of finished tasks.
//!
//! The 2023 Main Round folder (`2023 Competition/Main Round Evaluation Instances` of
//! MAPF-Competition/Benchmark-Archive) holds `simulation_time.json` (`{"I-03": 500, ...}`)
//! and `best_solutions/MR23-I-03.json.zip`, the best entry's output JSON, whose
//! `numTaskFinished` is the best-known count. Both sit one folder above the instance JSON
//! (`random.domain/MR23-I-03.json`). They are read at run time, never copied into this
//! project; an instance outside that layout (the Example Instances) has neither.

use super::error::BenchError;
use std::io::Read;
use std::path::{Path, PathBuf};

/// The instance's key in `simulation_time.json`: `MR23-I-03` -> `I-03`.
fn key(name: &str) -> &str {
    name.split_once('-').map_or(name, |(_, k)| k)
}

/// The folder above the instance's domain folder (`Main Round Evaluation Instances`), from
/// the instance's absolute path, so that a bare file name given from inside the domain
/// folder finds it too.
fn round_folder(instance: &Path) -> PathBuf {
    let instance = std::path::absolute(instance).unwrap_or_else(|_| instance.to_path_buf());
    let dir = instance.parent().unwrap_or(Path::new("."));
    dir.parent().unwrap_or(Path::new(".")).to_path_buf()
}

/// The steps the competition ran `instance` for, from `simulation_time.json` one folder
/// up; `None` when there is no such file or it does not list the instance.
pub fn simulation_steps(instance: &Path, name: &str) -> Result<Option<u32>, BenchError> {
    let path = round_folder(instance).join("simulation_time.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(None);
    };
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
        format!(
            "{}: not JSON: {e} (the archive's file is a map from instance to steps)",
            path.display()
        )
    })?;
    Ok(v.get(key(name))
        .and_then(|s| s.as_u64())
        .and_then(|s| u32::try_from(s).ok()))
}

/// Where the best-known solution of `name` would be.
pub fn best_solution_path(instance: &Path, name: &str) -> PathBuf {
    round_folder(instance)
        .join("best_solutions")
        .join(format!("{name}.json.zip"))
}

/// The best-known finished tasks of `name`, from its zipped output JSON; `None` when the
/// archive has no such file (a fetched copy may lack the biggest ones).
pub fn best_known(instance: &Path, name: &str) -> Result<Option<u64>, BenchError> {
    let path = best_solution_path(instance, name);
    let Ok(file) = std::fs::File::open(&path) else {
        return Ok(None);
    };
    let bad = |detail: String| {
        BenchError::Setting(format!(
            "{}: {detail} (expected the archive's zipped output JSON; fetch it again with scripts/lorr-fetch.sh)",
            path.display()
        ))
    };
    let mut zip = zip::ZipArchive::new(file).map_err(|e| bad(format!("not a zip: {e}")))?;
    if zip.is_empty() {
        return Err(bad("the zip is empty".into()));
    }
    let entry = zip.by_index(0).map_err(|e| bad(e.to_string()))?;
    read_count(entry).map_err(bad).map(Some)
}

/// `numTaskFinished` of an output JSON read as a stream (the field comes before the paths,
/// so only the head of a file of hundreds of megabytes is read).
fn read_count(mut r: impl Read) -> Result<u64, String> {
    const KEY: &[u8] = b"\"numTaskFinished\"";
    const LIMIT: usize = 256 << 20;
    let mut buf = Vec::new();
    let mut chunk = vec![0u8; 1 << 16];
    loop {
        if let Some(at) = find(&buf, KEY) {
            let rest = &buf[at + KEY.len()..];
            if let Some(n) = number_after_colon(rest) {
                return Ok(n);
            }
        }
        let got = r.read(&mut chunk).map_err(|e| e.to_string())?;
        if got == 0 || buf.len() > LIMIT {
            return Err("no numTaskFinished field".into());
        }
        buf.extend_from_slice(&chunk[..got]);
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// `: 1234` followed by a non-digit; `None` while the number may still go on.
fn number_after_colon(rest: &[u8]) -> Option<u64> {
    let s = std::str::from_utf8(rest).ok().or_else(|| {
        // A chunk may end inside a multi-byte character; the number comes before it.
        std::str::from_utf8(&rest[..rest.len().min(64)]).ok()
    })?;
    let s = s.trim_start().strip_prefix(':')?.trim_start();
    let digits = s.bytes().take_while(u8::is_ascii_digit).count();
    if digits == 0 || digits == s.len() {
        return None;
    }
    s[..digits].parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_count_is_read_from_the_head_of_the_output() {
        let doc = br#"{"actionModel": "MAPF_T", "start": [[1, 2, "E"]], "numTaskFinished": 18472, "sumOfCost": 5}"#;
        assert_eq!(read_count(&doc[..]), Ok(18472));
        assert!(read_count(&br#"{"numTaskFinished": 12"#[..]).is_err());
        assert!(read_count(&br#"{"x": 1}"#[..]).is_err());
    }

    #[test]
    fn the_archive_layout_is_found() {
        let p = Path::new("/a/Main Round/random.domain/MR23-I-03.json");
        assert_eq!(key("MR23-I-03"), "I-03");
        assert_eq!(
            best_solution_path(p, "MR23-I-03"),
            Path::new("/a/Main Round/best_solutions/MR23-I-03.json.zip")
        );
        assert_eq!(simulation_steps(p, "MR23-I-03").unwrap(), None);
        assert_eq!(best_known(p, "MR23-I-03").unwrap(), None);
        // A bare file name is the current folder's: the round is its parent.
        let here = std::env::current_dir().unwrap();
        assert_eq!(
            best_solution_path(Path::new("MR23-I-03.json"), "MR23-I-03"),
            here.parent()
                .unwrap()
                .join("best_solutions/MR23-I-03.json.zip")
        );
    }
}
