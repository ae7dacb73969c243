//! Running a sweep on a Slurm cluster as a job array: one member per array
//! task. `colony sweep FILE --slurm` writes `DIR/sweep.sbatch`; each task
//! runs `colony sweep FILE --out DIR --array-task`, which reads
//! `SLURM_ARRAY_TASK_ID` and runs that member. The array lists only the
//! members without a marker, so submitting again after a partial run
//! reruns just the rest.

use super::{Sweep, is_complete};
use crate::run::RunError;
use std::path::{Path, PathBuf};

/// Resources and limits of the job array.
#[derive(Clone, Debug, Default)]
pub struct SlurmOptions {
    /// Job name (default `colony-<sweep file name>`).
    pub job_name: Option<String>,
    /// Time limit per member (`--time`, e.g. `24:00:00`).
    pub time: Option<String>,
    /// Memory per member (`--mem`, e.g. `2G`).
    pub mem: Option<String>,
    /// Partition (`--partition`).
    pub partition: Option<String>,
    /// Account (`--account`).
    pub account: Option<String>,
    /// Most array tasks running at once (`--array=…%N`).
    pub max_running: Option<usize>,
    /// Force-kernel threads per member; also `--cpus-per-task`.
    pub threads: usize,
    /// Further `#SBATCH` options, each written as given (e.g. `--qos=long`).
    pub extra: Vec<String>,
}

/// `0-3,5,7-9` for `[0, 1, 2, 3, 5, 7, 8, 9]` (sorted, distinct).
pub fn array_ranges(ks: &[usize]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < ks.len() {
        let mut j = i;
        while j + 1 < ks.len() && ks[j + 1] == ks[j] + 1 {
            j += 1;
        }
        parts.push(if i == j {
            ks[i].to_string()
        } else {
            format!("{}-{}", ks[i], ks[j])
        });
        i = j + 1;
    }
    parts.join(",")
}

/// A word for a shell script, single-quoted.
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

fn line_safe(what: &str, s: &str) -> Result<(), RunError> {
    if s.contains(['\n', '\r']) {
        return Err(RunError::Input(format!("{what}: must be one line")));
    }
    Ok(())
}

/// Write `out/sweep.sbatch` for the members of `sweep` without a marker
/// and return its path and the number of array tasks; `None` when every
/// member is complete. Paths in the script are absolute (the output
/// folder must be on a file system the compute nodes share).
pub fn write_script(
    sweep: &Sweep,
    sweep_file: &Path,
    out: &Path,
    exe: &Path,
    opts: &SlurmOptions,
) -> Result<Option<(PathBuf, usize)>, RunError> {
    sweep.ensure_plan(out)?;
    std::fs::create_dir_all(out.join("logs"))
        .map_err(|e| RunError::Io(format!("creating {}/logs: {e}", out.display())))?;
    let abs = |p: &Path| {
        std::fs::canonicalize(p)
            .map_err(|e| RunError::Io(format!("{}: {e}", p.display())))
            .map(|p| p.display().to_string())
    };
    let (out_abs, file_abs, exe_abs) = (abs(out)?, abs(sweep_file)?, abs(exe)?);
    let todo: Vec<usize> = (0..sweep.members.len())
        .filter(|&k| !is_complete(out, k))
        .collect();
    if todo.is_empty() {
        return Ok(None);
    }
    let name = opts.job_name.clone().unwrap_or_else(|| {
        format!(
            "colony-{}",
            sweep_file
                .file_stem()
                .map_or("sweep".into(), |s| s.to_string_lossy().into_owned())
        )
    });
    let mut array = array_ranges(&todo);
    if let Some(n) = opts.max_running {
        array = format!("{array}%{n}");
    }
    let mut s = String::from("#!/bin/bash\n");
    let mut opt = |k: &str, v: &str| -> Result<(), RunError> {
        line_safe(k, v)?;
        s.push_str(&format!("#SBATCH --{k}={v}\n"));
        Ok(())
    };
    opt("job-name", &name)?;
    opt("array", &array)?;
    opt("ntasks", "1")?;
    opt("cpus-per-task", &opts.threads.to_string())?;
    if let Some(t) = &opts.time {
        opt("time", t)?;
    }
    if let Some(m) = &opts.mem {
        opt("mem", m)?;
    }
    if let Some(p) = &opts.partition {
        opt("partition", p)?;
    }
    if let Some(a) = &opts.account {
        opt("account", a)?;
    }
    opt("output", &format!("{out_abs}/logs/slurm-%A_%a.log"))?;
    for e in &opts.extra {
        line_safe("--sbatch-option", e)?;
        s.push_str(&format!("#SBATCH {e}\n"));
    }
    s.push_str(&format!(
        "# Written by `colony sweep --slurm` for {} ({} members, {} to run).\n\
         # Array task K runs member K of the sweep into {out_abs}/members/KKKK;\n\
         # submitting this script again after a partial run is safe (complete\n\
         # members are skipped), and `colony sweep FILE --slurm` rewrites it\n\
         # with only the unfinished members.\n",
        file_abs,
        sweep.members.len(),
        todo.len()
    ));
    s.push_str(&format!(
        "exec {} sweep {} --out {} --array-task --threads {}\n",
        quote(&exe_abs),
        quote(&file_abs),
        quote(&out_abs),
        opts.threads
    ));
    let path = out.join("sweep.sbatch");
    std::fs::write(&path, s).map_err(|e| RunError::Io(format!("{}: {e}", path.display())))?;
    Ok(Some((path, todo.len())))
}

/// Submit `script` with `sbatch --parsable`; returns the job id.
pub fn submit(script: &Path) -> Result<String, RunError> {
    let output = std::process::Command::new("sbatch")
        .arg("--parsable")
        .arg(script)
        .output()
        .map_err(|e| {
            RunError::Io(format!(
                "running sbatch: {e} (is Slurm installed here? the script is {})",
                script.display()
            ))
        })?;
    if !output.status.success() {
        return Err(RunError::Io(format!(
            "sbatch {} failed: {}",
            script.display(),
            String::from_utf8_lossy(&output.stderr).trim()
        )));
    }
    let text = String::from_utf8_lossy(&output.stdout);
    // --parsable prints `jobid` or `jobid;cluster`.
    Ok(text.trim().split(';').next().unwrap_or("").to_string())
}

/// The array task id Slurm gives this process (`SLURM_ARRAY_TASK_ID`).
pub fn array_task_id() -> Result<usize, RunError> {
    let v = std::env::var("SLURM_ARRAY_TASK_ID").map_err(|_| {
        RunError::Input(
            "--array-task: SLURM_ARRAY_TASK_ID is not set (this is for a Slurm array task; give --member K to run one member by hand)".into(),
        )
    })?;
    v.trim().parse().map_err(|_| {
        RunError::Input(format!(
            "--array-task: SLURM_ARRAY_TASK_ID = {v:?} is not a member index"
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_compress_runs() {
        assert_eq!(array_ranges(&[0, 1, 2, 3, 5, 7, 8, 9]), "0-3,5,7-9");
        assert_eq!(array_ranges(&[4]), "4");
        assert_eq!(quote("a'b"), r"'a'\''b'");
    }
}
