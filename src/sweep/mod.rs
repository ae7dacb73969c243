//! Sweeps: one file that names a base scenario, the settings to vary and the
//! seeds; expanded into members, each a scenario run into its own folder.
//!
//! ```ron
//! (
//!     scenario: "../scenarios/droplet.ron",      // relative to this file
//!     seeds: 10,                                 // seeds 1..=10; or a list [3, 7]
//!     set: {"stop.cells": 2000},                 // fixed changes, every member
//!     vary: [                                    // the grid: every combination
//!         (path: "populations.1.aspect_ratio", name: "a_B", range: (from: 2, to: 15, step: 1)),
//!         (path: "stepper", values: [Euler(dt: 0.005), Rkc(dt: 0.2)]),
//!     ],
//! )
//! ```
//!
//! Paths are described in [`tree`]. Members are numbered from 0 over the
//! grid, the first `vary` entry outermost and seeds innermost. A sweep's
//! output folder holds `params.csv` (each parameter's name and path),
//! `members.csv` (the plan: member, folder, seed, the value of each
//! parameter), `members/NNNN/` (one run each, with its `run.ron`, and the
//! completion marker `done` written last) and `logs/`.

pub mod local;
pub mod slurm;
pub mod tree;

use crate::run::{RunError, RunOptions, RunSummary};
use crate::scenario::{InputError, PluginRegistry, Scenario, ron_options};
use ron::value::RawValue;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tree::{Node, parse_document, parse_value, set_path};

/// Name of the completion marker in a member's folder, written after its run ended normally.
pub const MARKER: &str = "done";

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    scenario: String,
    #[serde(default)]
    seeds: Option<Seeds>,
    #[serde(default)]
    set: BTreeMap<String, Box<RawValue>>,
    #[serde(default)]
    vary: Vec<VarySpec>,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum Seeds {
    Count(u64),
    List(Vec<u64>),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct VarySpec {
    path: String,
    #[serde(default)]
    name: Option<String>,
    #[serde(default)]
    values: Option<Vec<Box<RawValue>>>,
    #[serde(default)]
    range: Option<RangeSpec>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RangeSpec {
    from: Box<RawValue>,
    to: Box<RawValue>,
    step: Box<RawValue>,
}

/// One varied setting.
#[derive(Clone, Debug, PartialEq)]
pub struct Param {
    /// Column name in the sweep's CSV files (the `name` given, else the path).
    pub name: String,
    /// Dotted path into the scenario.
    pub path: String,
    /// Its values, as RON text.
    pub values: Vec<String>,
}

/// One run of a sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct Member {
    /// Index from 0.
    pub index: usize,
    /// Run seed.
    pub seed: u64,
    /// The value of each parameter (RON text), in [`Sweep::params`] order.
    pub values: Vec<String>,
    /// The member's scenario: the base scenario as written, with `set`, the
    /// parameter values and the seed applied.
    pub text: String,
}

/// A loaded, expanded and checked sweep.
#[derive(Debug)]
pub struct Sweep {
    /// The sweep file, as given.
    pub source: PathBuf,
    /// The base scenario file.
    pub scenario_path: PathBuf,
    /// Folder relative paths inside the scenario start from (the scenario file's).
    pub base_dir: PathBuf,
    /// The varied settings.
    pub params: Vec<Param>,
    /// Every member, in index order.
    pub members: Vec<Member>,
}

fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let col = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, col)
}

/// The RON text of a computed `f64`: shortest round trip after rounding to
/// 12 significant digits (so that `0.1 + 2 × 0.1` is written `0.3`), always
/// with a `.` or exponent so that it reads back as a real number.
pub fn tidy_number(x: f64) -> String {
    let r: f64 = format!("{x:.11e}").parse().unwrap_or(x);
    let s = format!("{r}");
    if s.contains(['.', 'e', 'E']) || s.contains("inf") || s.contains("NaN") {
        s
    } else {
        format!("{s}.0")
    }
}

fn range_values(r: &RangeSpec, what: &str) -> Result<Vec<String>, String> {
    let parse = |raw: &RawValue, field: &str| -> Result<Node, String> {
        let n = parse_value(raw.get_ron())
            .map_err(|e| format!("{what}.range.{field}: {}", e.message))?;
        if n.as_f64().is_none() {
            return Err(format!(
                "{what}.range.{field} must be a number (got {})",
                n.to_ron()
            ));
        }
        Ok(n)
    };
    let (from, to, step) = (
        parse(&r.from, "from")?,
        parse(&r.to, "to")?,
        parse(&r.step, "step")?,
    );
    let (a, b, h) = (
        from.as_f64().unwrap_or(0.0),
        to.as_f64().unwrap_or(0.0),
        step.as_f64().unwrap_or(0.0),
    );
    if !(a.is_finite() && b.is_finite() && h.is_finite() && h > 0.0 && b >= a) {
        return Err(format!(
            "{what}.range must have finite from ≤ to and step > 0 (got from {a}, to {b}, step {h})"
        ));
    }
    let n = ((b - a) / h + 1e-9).floor() as usize + 1;
    if n > 100_000 {
        return Err(format!("{what}.range has {n} values; at most 100,000"));
    }
    let ints = [&from, &to, &step]
        .iter()
        .all(|n| n.kind() == tree::Kind::Int);
    Ok((0..n)
        .map(|i| {
            let x = a + i as f64 * h;
            if ints {
                format!("{}", x.round() as i64)
            } else {
                tidy_number(x)
            }
        })
        .collect())
}

impl Sweep {
    /// Read the sweep file at `path`, expand it and check every member's
    /// scenario. Errors name the sweep file and the offending entry.
    pub fn load(path: &Path, registry: &PluginRegistry) -> Result<Self, InputError> {
        let src = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| InputError(format!("{src}: cannot read the sweep file: {e}")))?;
        let file: SweepFile = ron_options().from_str(&text).map_err(|e| {
            InputError(format!(
                "{src}:{}:{}: {}",
                e.span.start.line, e.span.start.col, e.code
            ))
        })?;
        let here = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let scenario_path = here.join(&file.scenario);
        let mut base = Scenario::load(&scenario_path, registry).map_err(|e| {
            InputError(format!(
                "{src}: scenario {:?} ({}): {e}",
                file.scenario,
                scenario_path.display()
            ))
        })?;
        base.resolve()
            .map_err(|e| InputError(format!("{src}: scenario {:?}: {e}", file.scenario)))?;
        let schema = parse_document(&base.resolved_ron())
            .map_err(|e| {
                InputError(format!(
                    "{src}: the resolved scenario cannot be read back: {}",
                    e.message
                ))
            })?
            .1;
        let base_text = std::fs::read_to_string(&scenario_path).map_err(|e| {
            InputError(format!(
                "{src}: cannot read {}: {e}",
                scenario_path.display()
            ))
        })?;
        let (attributes, mut written) = parse_document(&base_text).map_err(|e| {
            let (l, c) = line_col(&base_text, e.offset);
            InputError(format!(
                "{}:{l}:{c}: {} (while reading it for the sweep {src})",
                scenario_path.display(),
                e.message
            ))
        })?;
        for (p, raw) in &file.set {
            if p == "seed" {
                return Err(InputError(format!(
                    "{src}: set \"seed\": give the seeds with `seeds: …`"
                )));
            }
            let v = parse_value(raw.get_ron())
                .map_err(|e| InputError(format!("{src}: set {p:?}: {}", e.message)))?;
            set_path(&mut written, &schema, p, v)
                .map_err(|e| InputError(format!("{src}: set {p:?}: {e}")))?;
        }
        let mut params = Vec::new();
        for (i, v) in file.vary.iter().enumerate() {
            let what = format!("vary[{i}] ({:?})", v.path);
            if v.path == "seed" {
                return Err(InputError(format!(
                    "{src}: {what}: give the seeds with `seeds: …`, not as a parameter"
                )));
            }
            let values = match (&v.values, &v.range) {
                (Some(vals), None) => vals
                    .iter()
                    .map(|raw| {
                        parse_value(raw.get_ron())
                            .map(|n| n.to_ron())
                            .map_err(|e| format!("{what}.values: {}", e.message))
                    })
                    .collect::<Result<Vec<_>, _>>(),
                (None, Some(r)) => range_values(r, &what),
                _ => Err(format!(
                    "{what}: give either `values: […]` or `range: (from: …, to: …, step: …)`"
                )),
            }
            .map_err(|e| InputError(format!("{src}: {e}")))?;
            if values.is_empty() {
                return Err(InputError(format!("{src}: {what}: no values")));
            }
            let name = v.name.clone().unwrap_or_else(|| v.path.clone());
            if params
                .iter()
                .any(|p: &Param| p.name == name || p.path == v.path)
            {
                return Err(InputError(format!(
                    "{src}: {what}: the name or path is used twice"
                )));
            }
            if name.is_empty()
                || name.contains([',', '"', '\n'])
                || name == "member"
                || name == "seed"
                || name == "folder"
            {
                return Err(InputError(format!(
                    "{src}: {what}: name {name:?} must be non-empty, without commas or quotes, and not member, folder or seed"
                )));
            }
            // Check the path and each value's type once, with a clear message.
            for val in &values {
                let mut probe = written.clone();
                let node = parse_value(val)
                    .map_err(|e| InputError(format!("{src}: {what}: {}", e.message)))?;
                set_path(&mut probe, &schema, &v.path, node)
                    .map_err(|e| InputError(format!("{src}: {what}: {e}")))?;
            }
            params.push(Param {
                name,
                path: v.path.clone(),
                values,
            });
        }
        let seeds: Vec<u64> = match file.seeds {
            None => vec![base.settings.seed],
            Some(Seeds::Count(0)) => {
                return Err(InputError(format!("{src}: seeds: at least 1")));
            }
            Some(Seeds::Count(n)) => (1..=n).collect(),
            Some(Seeds::List(l)) if l.is_empty() => {
                return Err(InputError(format!("{src}: seeds: an empty list")));
            }
            Some(Seeds::List(l)) => l,
        };
        let combos: usize = params.iter().map(|p| p.values.len()).product();
        let total = combos.saturating_mul(seeds.len());
        if total > 1_000_000 {
            return Err(InputError(format!(
                "{src}: {total} members; at most 1,000,000"
            )));
        }
        let base_dir = base.base_dir.clone();
        let mut members = Vec::with_capacity(total);
        for c in 0..combos {
            // Mixed-radix digits of c, the first parameter outermost.
            let mut rest = c;
            let mut pick = vec![0; params.len()];
            for (k, p) in params.iter().enumerate().rev() {
                pick[k] = rest % p.values.len();
                rest /= p.values.len();
            }
            let values: Vec<String> = params
                .iter()
                .zip(&pick)
                .map(|(p, &i)| p.values[i].clone())
                .collect();
            for &seed in &seeds {
                let mut node = written.clone();
                for (p, v) in params.iter().zip(&values) {
                    let v = parse_value(v).map_err(|e| InputError(e.message))?;
                    set_path(&mut node, &schema, &p.path, v)
                        .map_err(|e| InputError(format!("{src}: {:?}: {e}", p.path)))?;
                }
                set_path(&mut node, &schema, "seed", Node::Atom(seed.to_string()))
                    .map_err(|e| InputError(format!("{src}: seed: {e}")))?;
                let mut text = String::new();
                for a in &attributes {
                    text.push_str(a);
                    text.push('\n');
                }
                text.push_str(&node.to_ron_document());
                let member = Member {
                    index: members.len(),
                    seed,
                    values: values.clone(),
                    text,
                };
                let mut scenario = member_scenario(&src, &params, &member, &base_dir, registry)?;
                scenario.resolve()?;
                members.push(member);
            }
        }
        Ok(Self {
            source: path.to_path_buf(),
            scenario_path,
            base_dir,
            params,
            members,
        })
    }

    /// A one-line description of member `k`: its parameter values and seed.
    pub fn describe(&self, k: usize) -> String {
        describe(&self.params, &self.members[k])
    }

    /// Member `k`'s scenario, parsed and resolved, ready to run.
    pub fn scenario(&self, k: usize, registry: &PluginRegistry) -> Result<Scenario, InputError> {
        let member = self.members.get(k).ok_or_else(|| {
            InputError(format!(
                "{}: member {k} does not exist: the sweep has {} members (0 to {})",
                self.source.display(),
                self.members.len(),
                self.members.len().saturating_sub(1)
            ))
        })?;
        let src = self.source.display().to_string();
        let mut s = member_scenario(&src, &self.params, member, &self.base_dir, registry)?;
        s.resolve()?;
        Ok(s)
    }
}

fn describe(params: &[Param], m: &Member) -> String {
    let mut parts: Vec<String> = params
        .iter()
        .zip(&m.values)
        .map(|(p, v)| format!("{} = {v}", p.name))
        .collect();
    parts.push(format!("seed = {}", m.seed));
    format!("member {} ({})", m.index, parts.join(", "))
}

fn member_scenario(
    src: &str,
    params: &[Param],
    m: &Member,
    base_dir: &Path,
    registry: &PluginRegistry,
) -> Result<Scenario, InputError> {
    let name = format!("{src} {}", describe(params, m));
    let mut s = Scenario::parse(&m.text, &name, registry)?;
    s.base_dir = base_dir.to_path_buf();
    Ok(s)
}

/// Folder of member `k` (of `n`) under the sweep's output folder.
pub fn member_dir(out: &Path, k: usize) -> PathBuf {
    out.join("members").join(format!("{k:04}"))
}

/// Whether member `k` finished (its marker exists).
pub fn is_complete(out: &Path, k: usize) -> bool {
    member_dir(out, k).join(MARKER).is_file()
}

/// The plan of a sweep's output folder: `params.csv` and `members.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// `(name, path)` of each parameter.
    pub params: Vec<(String, String)>,
    /// One row per member: index, folder (relative to the output folder), seed, values.
    pub members: Vec<PlanRow>,
}

/// One member in [`Plan`].
#[derive(Clone, Debug, PartialEq)]
pub struct PlanRow {
    /// Member index.
    pub member: usize,
    /// Folder relative to the sweep's output folder.
    pub folder: String,
    /// Seed.
    pub seed: u64,
    /// Parameter values (RON text).
    pub values: Vec<String>,
}

impl Sweep {
    /// This sweep's plan.
    pub fn plan(&self) -> Plan {
        Plan {
            params: self
                .params
                .iter()
                .map(|p| (p.name.clone(), p.path.clone()))
                .collect(),
            members: self
                .members
                .iter()
                .map(|m| PlanRow {
                    member: m.index,
                    folder: format!("members/{:04}", m.index),
                    seed: m.seed,
                    values: m.values.clone(),
                })
                .collect(),
        }
    }

    /// Write the plan into `out`, or, if `out` already holds one (an earlier
    /// start of this sweep), check that it is this sweep's.
    pub fn ensure_plan(&self, out: &Path) -> Result<(), RunError> {
        let plan = self.plan();
        if out.join("members.csv").exists() {
            let old = Plan::read(out)?;
            if old != plan {
                let why = if old.params != plan.params {
                    "its parameters differ".to_string()
                } else if old.members.len() != plan.members.len() {
                    format!(
                        "it has {} members, this sweep {}",
                        old.members.len(),
                        plan.members.len()
                    )
                } else {
                    let k = old
                        .members
                        .iter()
                        .zip(&plan.members)
                        .position(|(a, b)| a != b)
                        .unwrap_or(0);
                    format!("member {k} differs")
                };
                return Err(RunError::Input(format!(
                    "--out {}: holds another sweep ({why}, see its members.csv); give another --out, or delete the folder to start over",
                    out.display()
                )));
            }
            return Ok(());
        }
        std::fs::create_dir_all(out.join("members"))
            .map_err(|e| RunError::Io(format!("creating {}: {e}", out.display())))?;
        plan.write(out)
    }
}

fn io(path: &Path, e: impl std::fmt::Display) -> RunError {
    RunError::Io(format!("{}: {e}", path.display()))
}

impl Plan {
    /// Write `params.csv` and `members.csv` into `out`.
    pub fn write(&self, out: &Path) -> Result<(), RunError> {
        let p = out.join("params.csv");
        let mut w = csv::Writer::from_path(&p).map_err(|e| io(&p, e))?;
        w.write_record(["name", "path"]).map_err(|e| io(&p, e))?;
        for (n, path) in &self.params {
            w.write_record([n, path]).map_err(|e| io(&p, e))?;
        }
        w.flush().map_err(|e| io(&p, e))?;
        let m = out.join("members.csv");
        let mut w = csv::Writer::from_path(&m).map_err(|e| io(&m, e))?;
        let mut header = vec!["member".to_string(), "folder".into(), "seed".into()];
        header.extend(self.params.iter().map(|p| p.0.clone()));
        w.write_record(&header).map_err(|e| io(&m, e))?;
        for r in &self.members {
            let mut rec = vec![r.member.to_string(), r.folder.clone(), r.seed.to_string()];
            rec.extend(r.values.iter().cloned());
            w.write_record(&rec).map_err(|e| io(&m, e))?;
        }
        w.flush().map_err(|e| io(&m, e))
    }

    /// Read the plan of the sweep output folder `out`.
    pub fn read(out: &Path) -> Result<Self, RunError> {
        let p = out.join("params.csv");
        let m = out.join("members.csv");
        if !m.is_file() || !p.is_file() {
            return Err(RunError::Input(format!(
                "{}: not a sweep output folder (no members.csv and params.csv; `colony sweep FILE --out DIR` writes them)",
                out.display()
            )));
        }
        let bad = |path: &Path, line: usize, what: &str| {
            RunError::Input(format!("{}:{line}: {what}", path.display()))
        };
        let mut params = Vec::new();
        let mut r = csv::Reader::from_path(&p).map_err(|e| io(&p, e))?;
        for (i, rec) in r.records().enumerate() {
            let rec = rec.map_err(|e| io(&p, e))?;
            if rec.len() != 2 {
                return Err(bad(&p, i + 2, "expected 2 fields: name,path"));
            }
            params.push((rec[0].to_string(), rec[1].to_string()));
        }
        let mut r = csv::Reader::from_path(&m).map_err(|e| io(&m, e))?;
        let header = r.headers().map_err(|e| io(&m, e))?.clone();
        let names: Vec<&str> = header.iter().skip(3).collect();
        if header.len() < 3
            || &header[0] != "member"
            || &header[1] != "folder"
            || &header[2] != "seed"
            || names != params.iter().map(|p| p.0.as_str()).collect::<Vec<_>>()
        {
            return Err(bad(
                &m,
                1,
                "the header must be member,folder,seed and the names in params.csv",
            ));
        }
        let mut members = Vec::new();
        for (i, rec) in r.records().enumerate() {
            let rec = rec.map_err(|e| io(&m, e))?;
            let line = i + 2;
            let member = rec[0]
                .parse()
                .map_err(|_| bad(&m, line, "member must be a whole number"))?;
            let seed = rec[2]
                .parse()
                .map_err(|_| bad(&m, line, "seed must be a whole number"))?;
            members.push(PlanRow {
                member,
                folder: rec[1].to_string(),
                seed,
                values: rec.iter().skip(3).map(str::to_string).collect(),
            });
        }
        Ok(Self { params, members })
    }
}

/// How running one member ended.
#[derive(Debug)]
pub enum MemberOutcome {
    /// It had finished before: nothing was run.
    AlreadyComplete,
    /// It ran to its stop condition; the marker is written.
    Complete(RunSummary),
    /// It was interrupted: no marker, it reruns next time.
    Interrupted(RunSummary),
}

/// Run member `k` of `sweep` in this process, into `member_dir(out, k)`:
/// skipped if complete; otherwise its folder is cleared, the member runs
/// from the start, and the marker is written last.
pub fn run_member(
    sweep: &Sweep,
    out: &Path,
    k: usize,
    registry: &PluginRegistry,
    opts: RunOptions,
) -> Result<MemberOutcome, RunError> {
    let mut scenario = sweep.scenario(k, registry)?;
    let dir = member_dir(out, k);
    if dir.join(MARKER).is_file() {
        return Ok(MemberOutcome::AlreadyComplete);
    }
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(|e| io(&dir, format!("clearing: {e}")))?;
    }
    let opts = RunOptions {
        out: dir.clone(),
        force: false,
        ..opts
    };
    let summary = crate::run::run(&mut scenario, &opts)?;
    if summary.interrupted {
        return Ok(MemberOutcome::Interrupted(summary));
    }
    let marker = format!(
        "// {} of {}: complete.\n(t_over_T: {}, cells: {}, steps: {}, wall_s: {})\n",
        sweep.describe(k),
        sweep.source.display(),
        summary.t_over_t,
        summary.cells,
        summary.steps,
        summary.wall.as_secs_f64()
    );
    let tmp = dir.join(format!("{MARKER}.tmp"));
    std::fs::write(&tmp, marker).map_err(|e| io(&tmp, e))?;
    std::fs::rename(&tmp, dir.join(MARKER)).map_err(|e| io(&tmp, e))?;
    Ok(MemberOutcome::Complete(summary))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_are_inclusive_and_tidy() {
        let r = |t: &str| -> RangeSpec { ron_options().from_str(t).unwrap() };
        assert_eq!(
            range_values(&r("(from: 2, to: 6, step: 2)"), "x").unwrap(),
            ["2", "4", "6"]
        );
        assert_eq!(
            range_values(&r("(from: 0.1, to: 0.5, step: 0.1)"), "x").unwrap(),
            ["0.1", "0.2", "0.3", "0.4", "0.5"]
        );
        assert_eq!(
            range_values(&r("(from: 2, to: 3, step: 0.5)"), "x").unwrap(),
            ["2.0", "2.5", "3.0"]
        );
        assert!(range_values(&r("(from: 3, to: 2, step: 1)"), "x").is_err());
        assert!(range_values(&r("(from: 1, to: 2, step: 0)"), "x").is_err());
    }
}
