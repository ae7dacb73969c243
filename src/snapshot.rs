//! Reading snapshot files back: `snapshots/frame_NNNNN.csv`, a row per
//! cell (`id,parent,population,x,y,theta,length,growth_rate`, then the
//! measurements' per-cell columns; see [`crate::output`]). One reader
//! serves every tool that reads them: pictures ([`crate::render`]), the
//! lineage ([`crate::lineage`]), the accuracy comparison
//! ([`crate::accuracy`]) and `cells_from_file`, which also reads files
//! made in other tools (so fields are trimmed, and columns may come in any
//! order).
//!
//! Required columns: `x, y, theta, length` (finite numbers in every row)
//! and `population`. `id` and `parent` are cell ids when present (an empty
//! field is no id: a founder's parent, or a cell that takes a new one).
//! Every other column is numeric when each of its fields is a number or
//! empty (NaN).

use crate::run::RunError;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What is wrong with a snapshot file, and on which line (the header is
/// line 1) when it is one row's.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameError {
    /// Line of the file, when the error is one row's.
    pub line: Option<u64>,
    /// What is wrong.
    pub message: String,
}

impl FrameError {
    fn at(line: u64, message: String) -> Self {
        Self {
            line: Some(line),
            message,
        }
    }

    /// The error as `file:line: message` (or `file: message`).
    pub fn in_file(&self, file: &Path) -> String {
        match self.line {
            Some(line) => format!("{}:{line}: {}", file.display(), self.message),
            None => format!("{}: {}", file.display(), self.message),
        }
    }
}

impl std::fmt::Display for FrameError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.line {
            Some(line) => write!(f, "line {line}: {}", self.message),
            None => f.write_str(&self.message),
        }
    }
}

/// A column of cell ids: one per row (`None` for an empty field), or the
/// first field that is not an id.
type Ids = Result<Vec<Option<u64>>, FrameError>;

/// One snapshot: a row per cell.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Frame {
    /// The header, in order.
    pub columns: Vec<String>,
    /// Line of the file each row starts on (the header is line 1).
    pub lines: Vec<u64>,
    /// Population name of each cell.
    pub population: Vec<String>,
    /// Centre x, in `d`.
    pub x: Vec<f64>,
    /// Centre y, in `d`.
    pub y: Vec<f64>,
    /// Axis angle θ in radians.
    pub theta: Vec<f64>,
    /// Tip-to-tip length `l`, caps included, in `d`.
    pub length: Vec<f64>,
    /// Every numeric column by name (an empty field is NaN).
    pub numeric: BTreeMap<String, Vec<f64>>,
    /// The first field that is not a number, of each other column but
    /// `population`.
    not_numeric: BTreeMap<String, FrameError>,
    id: Option<Ids>,
    parent: Option<Ids>,
}

/// The columns every snapshot has, in the order the messages name them.
const REQUIRED: [&str; 5] = ["x", "y", "theta", "length", "population"];

impl Frame {
    /// Number of cells.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// Whether the frame has no cells.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Read a snapshot file. A file that cannot be opened is an I/O error;
    /// one that is not a snapshot is bad input, named `file:line: …`.
    pub fn read(path: &Path) -> Result<Self, RunError> {
        let file = std::fs::File::open(path)
            .map_err(|e| RunError::Io(format!("cannot read {}: {e}", path.display())))?;
        Self::from_reader(file).map_err(|e| RunError::Input(e.in_file(path)))
    }

    /// Parse the text of a snapshot file.
    pub fn parse(text: &str) -> Result<Self, FrameError> {
        Self::from_reader(text.as_bytes())
    }

    fn from_reader(source: impl std::io::Read) -> Result<Self, FrameError> {
        let whole = |e: &dyn std::fmt::Display| FrameError {
            line: None,
            message: e.to_string(),
        };
        let mut rdr = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_reader(source);
        let columns: Vec<String> = rdr
            .headers()
            .map_err(|e| whole(&e))?
            .iter()
            .map(str::to_string)
            .collect();
        let find = |name: &str| columns.iter().position(|c| c == name);
        let mut required = [0; 5];
        for (slot, name) in required.iter_mut().zip(REQUIRED) {
            *slot = find(name).ok_or_else(|| {
                whole(&format!(
                    "missing column `{name}` (the file has: {}; needed: {})",
                    columns.join(", "),
                    REQUIRED.join(", ")
                ))
            })?;
        }
        let [ix, iy, it, il, ip] = required;
        let (id_col, parent_col) = (find("id"), find("parent"));
        let mut frame = Frame {
            id: id_col.map(|_| Ok(Vec::new())),
            parent: parent_col.map(|_| Ok(Vec::new())),
            ..Self::default()
        };
        let mut values: Vec<Vec<f64>> = vec![Vec::new(); columns.len()];
        let mut bad: Vec<Option<FrameError>> = vec![None; columns.len()];
        for rec in rdr.records() {
            let rec = rec.map_err(|e| whole(&e))?;
            let line = rec.position().map_or(0, |p| p.line());
            for (k, field) in rec.iter().enumerate() {
                if k == ip {
                    frame.population.push(field.to_string());
                    continue;
                }
                let v = if field.is_empty() {
                    f64::NAN
                } else {
                    field.parse::<f64>().unwrap_or_else(|_| {
                        let message = format!("column `{}`: {field:?} is not a number", columns[k]);
                        bad[k].get_or_insert(FrameError::at(line, message));
                        f64::NAN
                    })
                };
                if [ix, iy, it, il].contains(&k) {
                    if let Some(e) = bad[k].take() {
                        return Err(e);
                    }
                    if !v.is_finite() {
                        let v = if field.is_empty() { "\"\"" } else { field };
                        let message = format!("column `{}`: {v} is not finite", columns[k]);
                        return Err(FrameError::at(line, message));
                    }
                }
                values[k].push(v);
            }
            for (col, ids) in [(id_col, &mut frame.id), (parent_col, &mut frame.parent)] {
                if let (Some(k), Some(Ok(list))) = (col, ids.as_mut()) {
                    let field = &rec[k];
                    match field.parse() {
                        _ if field.is_empty() => list.push(None),
                        Ok(id) => list.push(Some(id)),
                        Err(_) => {
                            let message =
                                format!("column `{}`: {field:?} is not a cell id", columns[k]);
                            *ids = Some(Err(FrameError::at(line, message)));
                        }
                    }
                }
            }
            frame.lines.push(line);
        }
        for (k, name) in columns.iter().enumerate() {
            if k == ip {
                continue;
            }
            match bad[k].take() {
                None => {
                    frame
                        .numeric
                        .insert(name.clone(), std::mem::take(&mut values[k]));
                }
                Some(e) => {
                    frame.not_numeric.insert(name.clone(), e);
                }
            }
        }
        let take = |n: &str| frame.numeric[n].clone();
        (frame.x, frame.y, frame.theta, frame.length) =
            (take("x"), take("y"), take("theta"), take("length"));
        frame.columns = columns;
        Ok(frame)
    }

    /// The numeric column `name`: `Ok(None)` when the file has no such
    /// column, the first field that is not a number when it has one.
    pub fn number_column(&self, name: &str) -> Result<Option<&[f64]>, &FrameError> {
        match (self.numeric.get(name), self.not_numeric.get(name)) {
            (_, Some(e)) => Err(e),
            (values, None) => Ok(values.map(Vec::as_slice)),
        }
    }

    /// The `id` column: `Ok(None)` when the file has none, `None` for an
    /// empty field, or the first field that is not a cell id.
    pub fn id(&self) -> Result<Option<&[Option<u64>]>, &FrameError> {
        ids(&self.id)
    }

    /// The `parent` column, as [`Self::id`].
    pub fn parent(&self) -> Result<Option<&[Option<u64>]>, &FrameError> {
        ids(&self.parent)
    }

    /// The `id` of every row, required: for readers that match cells
    /// across frames.
    pub fn required_ids(&self) -> Result<Vec<u64>, FrameError> {
        let ids = self.id().map_err(Clone::clone)?.ok_or_else(|| FrameError {
            line: None,
            message: "missing column `id`".into(),
        })?;
        ids.iter()
            .zip(&self.lines)
            .map(|(id, &line)| {
                id.ok_or_else(|| FrameError::at(line, "column `id` is empty".into()))
            })
            .collect()
    }
}

fn ids(column: &Option<Ids>) -> Result<Option<&[Option<u64>]>, &FrameError> {
    match column {
        None => Ok(None),
        Some(Ok(list)) => Ok(Some(list)),
        Some(Err(e)) => Err(e),
    }
}

/// Snapshot files of the run in `dir`: `(frame index, path)`, in frame order.
pub fn snapshot_files(dir: &Path) -> Result<Vec<(u64, PathBuf)>, RunError> {
    let snaps = dir.join("snapshots");
    let entries = std::fs::read_dir(&snaps).map_err(|e| {
        RunError::Input(format!(
            "{}: cannot list snapshots ({e}); is {} the output folder of a run?",
            snaps.display(),
            dir.display()
        ))
    })?;
    let mut files: Vec<(u64, PathBuf)> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            let k = name
                .strip_prefix("frame_")?
                .strip_suffix(".csv")?
                .parse()
                .ok()?;
            Some((k, e.path()))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(RunError::Input(format!(
            "{}: no snapshot files (frame_NNNNN.csv)",
            snaps.display()
        )));
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "id,parent,population,x,y,theta,length,growth_rate";

    #[test]
    fn reads_every_column_and_the_ids() {
        let f = Frame::parse(&format!(
            "{HEADER},s_r,note\n7,,A,1,2,0.5,3,,0.25,x\n 9 , 7 ,B,4,5,0,1,0.001,,y\n"
        ))
        .unwrap();
        assert_eq!(f.len(), 2);
        assert_eq!(f.lines, [2, 3]);
        assert_eq!(f.population, ["A", "B"]);
        assert_eq!(
            (f.x[1], f.y[1], f.theta[0], f.length[0]),
            (4.0, 5.0, 0.5, 3.0)
        );
        assert_eq!(f.id().unwrap().unwrap(), [Some(7), Some(9)]);
        assert_eq!(f.parent().unwrap().unwrap(), [None, Some(7)]);
        assert_eq!(f.required_ids().unwrap(), [7, 9]);
        let rate = f.number_column("growth_rate").unwrap().unwrap();
        assert!(rate[0].is_nan() && rate[1] == 0.001);
        assert_eq!(f.number_column("s_r").unwrap().unwrap()[0], 0.25);
        assert!(f.number_column("absent").unwrap().is_none());
        // A text column is not numeric, and says where.
        let e = f.number_column("note").unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 2: column `note`: \"x\" is not a number"
        );
        assert!(!f.numeric.contains_key("note") && !f.numeric.contains_key("population"));
    }

    #[test]
    fn errors_name_the_line_and_the_column() {
        let e = Frame::parse("id,population,x,y,length\n").unwrap_err();
        assert_eq!(
            e.to_string(),
            "missing column `theta` (the file has: id, population, x, y, length; needed: x, y, theta, length, population)"
        );
        let e = Frame::parse(&format!("{HEADER}\n1,,A,0,0,0,1,\n2,,A,abc,0,0,1,\n")).unwrap_err();
        assert_eq!(e.to_string(), "line 3: column `x`: \"abc\" is not a number");
        let e = Frame::parse(&format!("{HEADER}\n1,,A,0,NaN,0,1,\n")).unwrap_err();
        assert_eq!(e.to_string(), "line 2: column `y`: NaN is not finite");
        let e = Frame::parse(&format!("{HEADER}\n1,,A,0,0,0,,\n")).unwrap_err();
        assert_eq!(e.to_string(), "line 2: column `length`: \"\" is not finite");
        assert_eq!(
            e.in_file(Path::new("f.csv")),
            "f.csv:2: column `length`: \"\" is not finite"
        );
        // Ids: reported when asked for, so a reader that ignores them can.
        let f = Frame::parse(&format!("{HEADER}\n1,,A,0,0,0,1,\ncell2,1.5,A,0,0,0,1,\n")).unwrap();
        assert_eq!(
            f.id().unwrap_err().to_string(),
            "line 3: column `id`: \"cell2\" is not a cell id"
        );
        assert_eq!(
            f.parent().unwrap_err().to_string(),
            "line 3: column `parent`: \"1.5\" is not a cell id"
        );
        let f = Frame::parse("population,x,y,theta,length\nA,0,0,0,1\n").unwrap();
        assert!(f.id().unwrap().is_none());
        assert_eq!(f.required_ids().unwrap_err().message, "missing column `id`");
        let f = Frame::parse(&format!("{HEADER}\n,,A,0,0,0,1,\n")).unwrap();
        assert_eq!(
            f.required_ids().unwrap_err().to_string(),
            "line 2: column `id` is empty"
        );
    }
}
