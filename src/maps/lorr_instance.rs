//! League of Robot Runners (LoRR) 2023 instances, read the way the competition's Start-Kit
//! reads them, so that `chs bench --lorr-instance` plays the competition's own problems.
//!
//! An instance is a JSON file (`MR23-I-03.json`) naming, relative to its own folder, a map
//! (`mapFile`, MovingAI `.map`), an agents file (`agentFile`) and a tasks file
//! (`taskFile`), with `teamSize`, `numTasksReveal` and `taskAssignmentStrategy`. The
//! agents and tasks files are a count on the first line, then one linearized cell index
//! (`row * width + col`) per line; lines starting with `#` are skipped, and only the first
//! comma-separated number of a line counts (`read_int_vec` in the Start-Kit's
//! `inc/common.h`, tag `2023-archive`). The first `teamSize` agents play. A map cell is an
//! obstacle when it is `@` or `T` and free otherwise (the Start-Kit's `Grid.cpp`: the
//! warehouses' `E` and `S` cells are floor).
//!
//! Every problem is a [`LorrError`] that names the file and what to fix; sizes are checked
//! against the files before anything is sized by them.

use super::error::MapError;
use crate::grid::Grid;
use std::path::{Path, PathBuf};

/// How the competition hands out tasks (`taskAssignmentStrategy`). Only the 2023 rule
/// every 2023 instance uses is played; the variant is here so that a rule can be added.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LorrAssignment {
    /// `roundrobin`: the Start-Kit's `InfAssignSystem` (the simulator's `RoundRobin`).
    RoundRobin,
}

/// A LoRR instance, read and checked.
#[derive(Clone, Debug)]
pub struct LorrInstance {
    /// The JSON file's stem, `MR23-I-03`.
    pub name: String,
    /// The JSON file itself.
    pub path: PathBuf,
    pub grid: Grid,
    /// The first `teamSize` starts, as cell indices (free cells, pairwise distinct).
    pub starts: Vec<u32>,
    /// The task list, as cell indices (free cells; they may repeat).
    pub tasks: Vec<u32>,
    pub assignment: LorrAssignment,
}

/// What is wrong with a LoRR instance, and what to fix.
#[derive(Debug, thiserror::Error)]
pub enum LorrError {
    #[error("cannot read {what} {}: {source} (check the path; instance files are found relative to the instance JSON's folder)", path.display())]
    Read {
        what: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not a LoRR instance JSON: {detail}", path.display())]
    Json { path: PathBuf, detail: String },
    #[error("{}: field {field:?} is missing or not {expected} (a LoRR 2023 instance names mapFile, agentFile, taskFile and teamSize)", path.display())]
    Field {
        path: PathBuf,
        field: &'static str,
        expected: &'static str,
    },
    #[error("{}: {field} {value:?} is not supported: {supported}", path.display())]
    Unsupported {
        path: PathBuf,
        field: &'static str,
        value: String,
        supported: &'static str,
    },
    #[error("{}: {err} (a MovingAI .map: type, height, width, map, then the rows)", path.display())]
    Map { path: PathBuf, err: MapError },
    #[error("{}: line {line}: {detail} (each line holds a cell index, row * width + col)", path.display())]
    Line {
        path: PathBuf,
        line: usize,
        detail: String,
    },
    #[error("{}: the first line declares {declared} entries but the file has {found} (fix the count or the list)", path.display())]
    Count {
        path: PathBuf,
        declared: usize,
        found: usize,
    },
    #[error("{}: teamSize {team} but the agents file {} lists {listed} agents (lower teamSize or use a bigger agents file)", path.display(), agents.display())]
    TeamSize {
        path: PathBuf,
        agents: PathBuf,
        team: usize,
        listed: usize,
    },
    #[error("{}: the tasks file lists no task (a LoRR instance needs at least one)", path.display())]
    NoTasks { path: PathBuf },
    #[error("{}: agents {first} and {second} both start on cell {cell} (each robot needs a cell of its own)", path.display())]
    SameStart {
        path: PathBuf,
        first: u32,
        second: usize,
        cell: u32,
    },
}

impl LorrError {
    fn line(path: &Path, line: usize, detail: impl Into<String>) -> LorrError {
        LorrError::Line {
            path: path.to_path_buf(),
            line,
            detail: detail.into(),
        }
    }
}

/// The instance JSON's fields, before the files they name are read.
struct Manifest {
    map: PathBuf,
    agents: PathBuf,
    tasks: PathBuf,
    team: usize,
    assignment: LorrAssignment,
}

/// Reads and checks the instance at `path` and the files it names.
pub fn read_lorr_instance(path: &Path) -> Result<LorrInstance, LorrError> {
    let text = read(path, "the LoRR instance")?;
    let m = manifest(path, &text)?;
    let grid = read_map(&m.map)?;
    let (agents, listed) = read_cells(&m.agents, &grid, Some(m.team), "start")?;
    if listed < m.team {
        return Err(LorrError::TeamSize {
            path: path.to_path_buf(),
            agents: m.agents,
            team: m.team,
            listed,
        });
    }
    check_distinct(&m.agents, &grid, &agents)?;
    let (tasks, _) = read_cells(&m.tasks, &grid, None, "task")?;
    if tasks.is_empty() {
        return Err(LorrError::NoTasks { path: m.tasks });
    }
    Ok(LorrInstance {
        name: path
            .file_stem()
            .map_or("lorr".into(), |s| s.to_string_lossy().into_owned()),
        path: path.to_path_buf(),
        grid,
        starts: agents,
        tasks,
        assignment: m.assignment,
    })
}

fn read(path: &Path, what: &'static str) -> Result<String, LorrError> {
    std::fs::read_to_string(path).map_err(|source| LorrError::Read {
        what,
        path: path.to_path_buf(),
        source,
    })
}

/// The JSON's fields, the files resolved against its folder (`driver.cpp`'s
/// `base_folder`).
fn manifest(path: &Path, text: &str) -> Result<Manifest, LorrError> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| LorrError::Json {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })?;
    let field = |field: &'static str, expected: &'static str| LorrError::Field {
        path: path.to_path_buf(),
        field,
        expected,
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    let file = |name: &'static str| {
        v.get(name)
            .and_then(|f| f.as_str())
            .map(|f| dir.join(f))
            .ok_or_else(|| field(name, "a file name"))
    };
    let team = v
        .get("teamSize")
        .and_then(|t| t.as_u64())
        .filter(|&t| t > 0)
        .ok_or_else(|| field("teamSize", "a positive integer"))?;
    let unsupported =
        |field: &'static str, value: String, supported: &'static str| LorrError::Unsupported {
            path: path.to_path_buf(),
            field,
            value,
            supported,
        };
    // The Start-Kit's default when the field is absent is 1 (`read_param_json`).
    let reveal = v.get("numTasksReveal").map_or(Some(1), |r| r.as_u64());
    if reveal != Some(1) {
        let value = v
            .get("numTasksReveal")
            .map_or(String::new(), |r| r.to_string());
        return Err(unsupported(
            "numTasksReveal",
            value,
            "only 1 (every 2023 instance reveals one task per robot)",
        ));
    }
    let assignment = match v.get("taskAssignmentStrategy").and_then(|s| s.as_str()) {
        Some("roundrobin") => LorrAssignment::RoundRobin,
        other => {
            return Err(unsupported(
                "taskAssignmentStrategy",
                other.unwrap_or("(missing)").into(),
                "only \"roundrobin\", the rule of every 2023 instance",
            ))
        }
    };
    Ok(Manifest {
        map: file("mapFile")?,
        agents: file("agentFile")?,
        tasks: file("taskFile")?,
        team: usize::try_from(team).map_err(|_| field("teamSize", "a positive integer"))?,
        assignment,
    })
}

/// The map, with the Start-Kit's rule for cells: `@` and `T` block, anything else is
/// floor. The rows are rewritten to `@` and `.` and read by the MovingAI parser, which
/// checks the header's sizes against the text.
fn read_map(path: &Path) -> Result<Grid, LorrError> {
    let text = read(path, "the map")?;
    let mut out = String::with_capacity(text.len());
    let mut body = false;
    for line in text.lines() {
        let line = line.trim_end_matches('\r');
        if body {
            out.extend(line.chars().map(|c| match c {
                '@' | 'T' => '@',
                c if c.is_whitespace() => c,
                _ => '.',
            }));
        } else {
            out.push_str(line);
            body = line.trim() == "map";
        }
        out.push('\n');
    }
    super::movingai::parse_map(&out).map_err(|err| LorrError::Map {
        path: path.to_path_buf(),
        err,
    })
}

/// A count line, then one cell per line: the first `take` cells (all when `None`), each
/// on the map and free. Returns the cells and the count the file declares.
fn read_cells(
    path: &Path,
    grid: &Grid,
    take: Option<usize>,
    what: &str,
) -> Result<(Vec<u32>, usize), LorrError> {
    let what_file = if what == "start" {
        "the agents file"
    } else {
        "the tasks file"
    };
    let text = read(path, what_file)?;
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.starts_with('#') && !l.is_empty());
    let (no, first) = lines
        .next()
        .ok_or_else(|| LorrError::line(path, 1, "the file is empty; it starts with a count"))?;
    let declared = first_number(path, no, first)?;
    let declared = usize::try_from(declared)
        .map_err(|_| LorrError::line(path, no, format!("the count {declared} is negative")))?;
    let found = text.lines().count().saturating_sub(1);
    if declared > found {
        return Err(LorrError::Count {
            path: path.to_path_buf(),
            declared,
            found,
        });
    }
    let want = take.map_or(declared, |t| t.min(declared));
    let mut cells = Vec::with_capacity(want);
    for (no, line) in lines.take(want) {
        cells.push(cell(path, grid, no, line, what)?);
    }
    if cells.len() < want {
        return Err(LorrError::Count {
            path: path.to_path_buf(),
            declared,
            found: cells.len(),
        });
    }
    Ok((cells, declared))
}

fn first_number(path: &Path, no: usize, line: &str) -> Result<i64, LorrError> {
    let token = line.split(',').next().unwrap_or("").trim();
    token
        .parse()
        .map_err(|_| LorrError::line(path, no, format!("{token:?} is not a number")))
}

fn cell(path: &Path, grid: &Grid, no: usize, line: &str, what: &str) -> Result<u32, LorrError> {
    let n = first_number(path, no, line)?;
    let cells = grid.len();
    let d = grid.dims();
    let idx = u32::try_from(n).ok().filter(|&i| (i as usize) < cells);
    let Some(idx) = idx else {
        return Err(LorrError::line(
            path,
            no,
            format!(
                "{what} {n} is outside the {}x{} map (cells 0..{cells})",
                d.height, d.width
            ),
        ));
    };
    if crate::grid::Passability::is_blocked(grid, idx) {
        let c = grid.cell(idx);
        return Err(LorrError::line(
            path,
            no,
            format!("{what} {idx} (row {}, col {}) is an obstacle", c.row, c.col),
        ));
    }
    Ok(idx)
}

/// No two robots start on one cell.
fn check_distinct(path: &Path, grid: &Grid, starts: &[u32]) -> Result<(), LorrError> {
    let mut first = vec![u32::MAX; grid.len()];
    for (i, &s) in starts.iter().enumerate() {
        let other = first[s as usize];
        if other != u32::MAX {
            return Err(LorrError::SameStart {
                path: path.to_path_buf(),
                first: other,
                second: i,
                cell: s,
            });
        }
        first[s as usize] = i as u32;
    }
    Ok(())
}

/// Small instances in the LoRR formats, for tests here and in `bench`.
#[cfg(test)]
pub(crate) mod fixture {
    use std::path::PathBuf;

    /// The instance JSON of [`lorr_fixture`]: two robots on a 3x4 map.
    pub const JSON: &str = r#"{"mapFile": "maps/m.map", "agentFile": "a.agents",
        "teamSize": 2, "taskFile": "t.tasks", "numTasksReveal": 1,
        "taskAssignmentStrategy": "roundrobin"}"#;

    /// A folder under the system's temporary folder, removed when dropped.
    pub struct Dir(pub PathBuf);

    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    /// The instance [`JSON`] with these agents and tasks files, in a fresh folder; the
    /// map is `....` / `.@T.` / `.ES.`.
    pub fn lorr_fixture(agents: &str, tasks: &str) -> (Dir, PathBuf) {
        lorr_fixture_with(JSON, agents, tasks)
    }

    pub fn lorr_fixture_with(json: &str, agents: &str, tasks: &str) -> (Dir, PathBuf) {
        use std::sync::atomic::{AtomicU32, Ordering};
        static N: AtomicU32 = AtomicU32::new(0);
        let dir = Dir(std::env::temp_dir().join(format!(
            "chs-lorr-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        )));
        let map = "type octile\nheight 3\nwidth 4\nmap\n....\n.@T.\n.ES.\n";
        std::fs::create_dir_all(dir.0.join("maps")).unwrap();
        std::fs::write(dir.0.join("maps/m.map"), map).unwrap();
        std::fs::write(dir.0.join("a.agents"), agents).unwrap();
        std::fs::write(dir.0.join("t.tasks"), tasks).unwrap();
        let p = dir.0.join("I-01.json");
        std::fs::write(&p, json).unwrap();
        (dir, p)
    }
}

#[cfg(test)]
mod tests {
    use super::fixture::{lorr_fixture, lorr_fixture_with as fixture, JSON};
    use super::*;

    #[test]
    fn an_instance_reads_as_the_start_kit_reads_it() {
        let (_d, p) = lorr_fixture("3\n0\n# a comment\n3,7\n11\n", "2\n9\n10\n");
        let inst = read_lorr_instance(&p).unwrap();
        assert_eq!(inst.name, "I-01");
        assert_eq!(inst.starts, vec![0, 3], "the first teamSize agents");
        assert_eq!(inst.tasks, vec![9, 10], "E and S are floor");
        assert!(
            inst.grid.blocked_at(crate::grid::Cell::new(1, 2)),
            "T blocks"
        );
        assert_eq!(inst.assignment, LorrAssignment::RoundRobin);
    }

    #[test]
    fn bad_files_say_what_is_wrong() {
        let err = |json: &str, a: &str, t: &str| {
            let (_d, p) = fixture(json, a, t);
            read_lorr_instance(&p).unwrap_err().to_string()
        };
        let e = err(JSON, "2\n0\n99\n", "1\n9\n");
        assert!(e.contains("start 99 is outside the 3x4 map"), "{e}");
        let e = err(JSON, "2\n0\n5\n", "1\n9\n");
        assert!(e.contains("start 5 (row 1, col 1) is an obstacle"), "{e}");
        let e = err(JSON, "1\n0\n", "1\n9\n");
        assert!(e.contains("teamSize 2 but the agents file"), "{e}");
        let e = err(JSON, "2\n0\nx\n", "1\n9\n");
        assert!(e.contains("line 3: \"x\" is not a number"), "{e}");
        let e = err(JSON, "2\n0\n3\n", "999999999\n9\n");
        assert!(
            e.contains("declares 999999999 entries but the file has 1"),
            "{e}"
        );
        let e = err(JSON, "2\n0\n0\n", "1\n9\n");
        assert!(e.contains("agents 0 and 1 both start on cell 0"), "{e}");
        let e = err(JSON, "2\n0\n3\n", "0\n");
        assert!(e.contains("lists no task"), "{e}");
        let e = err(&JSON.replace("a.agents", "nope.agents"), "", "");
        assert!(
            e.contains("cannot read the agents file") && e.contains("nope.agents"),
            "{e}"
        );
        let e = err(&JSON.replace("\"teamSize\": 2,", ""), "", "");
        assert!(e.contains("field \"teamSize\" is missing"), "{e}");
        let e = err(&JSON.replace("roundrobin", "greedy"), "", "");
        assert!(
            e.contains("taskAssignmentStrategy \"greedy\" is not supported"),
            "{e}"
        );
        let e = err(
            &JSON.replace("\"numTasksReveal\": 1", "\"numTasksReveal\": 2"),
            "",
            "",
        );
        assert!(e.contains("numTasksReveal \"2\" is not supported"), "{e}");
        let e = err("{", "", "");
        assert!(e.contains("not a LoRR instance JSON"), "{e}");
    }
}
