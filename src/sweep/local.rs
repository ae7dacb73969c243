//! Running a sweep on this machine, a bounded number of members at a time.
//!
//! Each member runs as a child process of the same binary
//! (`colony sweep FILE --out DIR --member K`), not as a thread of this one:
//! - isolation: a member that panics, aborts or runs out of memory takes
//!   down only itself, and process-wide state (the force kernel's task pool,
//!   environment settings such as `COLONY_PARALLEL_MIN_CELLS`) is never shared;
//! - one code path: a Slurm array task runs exactly the same command;
//! - Ctrl-C: children run in their own process group, so the terminal's
//!   SIGINT reaches only this process, which stops starting members and
//!   forwards one SIGINT per Ctrl-C to each running child. A child then
//!   writes its last frame and exits without a marker (it reruns next time);
//!   a second Ctrl-C makes the children exit at once.
//!
//! Each child's output (progress lines and its summary) goes to
//! `DIR/logs/member-NNNN.log`.

use super::{Sweep, is_complete};
use crate::run::RunError;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// How to run a sweep locally.
#[derive(Clone, Debug)]
pub struct LocalOptions {
    /// Members at a time.
    pub jobs: usize,
    /// Force-kernel threads per member.
    pub threads: usize,
    /// Print nothing but errors.
    pub quiet: bool,
    /// The `colony` binary the members run in (normally `std::env::current_exe()`).
    pub exe: PathBuf,
    /// Number of Ctrl-C presses so far; each one is forwarded to the running members.
    pub interrupts: Arc<AtomicUsize>,
}

/// How a local sweep went.
#[derive(Clone, Debug, Default)]
pub struct LocalReport {
    /// Members in the sweep.
    pub total: usize,
    /// Members that ran to completion now.
    pub ran: usize,
    /// Members complete from an earlier start, skipped.
    pub skipped: usize,
    /// Members that failed: index and a message.
    pub failed: Vec<(usize, String)>,
    /// Members interrupted (or never started because of an interrupt).
    pub unfinished: usize,
    /// Whether the user interrupted the sweep.
    pub interrupted: bool,
}

/// Path of member `k`'s log.
pub fn log_path(out: &Path, k: usize) -> PathBuf {
    out.join("logs").join(format!("member-{k:04}.log"))
}

fn last_line(path: &Path) -> String {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| {
            t.lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .map(str::to_string)
        })
        .unwrap_or_else(|| "(no output)".into())
}

#[cfg(unix)]
fn interrupt_child(child: &Child) {
    // SAFETY: kill(2) with a pid we spawned and have not reaped yet.
    unsafe {
        libc::kill(child.id() as libc::pid_t, libc::SIGINT);
    }
}

/// Elsewhere the children share the console, so its Ctrl-C reaches them directly.
#[cfg(not(unix))]
fn interrupt_child(_child: &Child) {}

struct Running {
    k: usize,
    child: Child,
    start: Instant,
}

/// Run every unfinished member of `sweep` (read from `sweep_file`) into `out`.
pub fn run_local(
    sweep: &Sweep,
    sweep_file: &Path,
    out: &Path,
    opts: &LocalOptions,
) -> Result<LocalReport, RunError> {
    sweep.ensure_plan(out)?;
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs)
        .map_err(|e| RunError::Io(format!("creating {}: {e}", logs.display())))?;
    let total = sweep.members.len();
    let mut pending: VecDeque<usize> = (0..total).filter(|&k| !is_complete(out, k)).collect();
    let mut report = LocalReport {
        total,
        skipped: total - pending.len(),
        ..Default::default()
    };
    let say = |m: String| {
        if !opts.quiet {
            eprintln!("colony sweep: {m}");
        }
    };
    say(format!(
        "{total} members, {} complete from an earlier start, {} to run, {} at a time; output in {}",
        report.skipped,
        pending.len(),
        opts.jobs,
        out.display()
    ));
    let jobs = opts.jobs.max(1);
    let mut running: Vec<Running> = Vec::new();
    let mut forwarded = 0;
    let mut finished = report.skipped;
    loop {
        let presses = opts.interrupts.load(Ordering::SeqCst);
        if presses > forwarded {
            for r in &running {
                interrupt_child(&r.child);
            }
            forwarded = presses;
            report.interrupted = true;
        }
        while presses == 0 && running.len() < jobs {
            let Some(k) = pending.pop_front() else { break };
            let log = log_path(out, k);
            let file = std::fs::File::create(&log)
                .map_err(|e| RunError::Io(format!("creating {}: {e}", log.display())))?;
            let err = file
                .try_clone()
                .map_err(|e| RunError::Io(format!("{}: {e}", log.display())))?;
            let mut cmd = Command::new(&opts.exe);
            cmd.arg("sweep")
                .arg(sweep_file)
                .arg("--out")
                .arg(out)
                .arg("--member")
                .arg(k.to_string())
                .arg("--threads")
                .arg(opts.threads.to_string())
                .stdin(Stdio::null())
                .stdout(file)
                .stderr(err);
            #[cfg(unix)]
            {
                use std::os::unix::process::CommandExt;
                cmd.process_group(0);
            }
            let child = cmd.spawn().map_err(|e| {
                RunError::Io(format!("starting member {k} ({}): {e}", opts.exe.display()))
            })?;
            running.push(Running {
                k,
                child,
                start: Instant::now(),
            });
        }
        if running.is_empty() && (pending.is_empty() || presses > 0) {
            break;
        }
        let mut i = 0;
        while i < running.len() {
            let status = running[i]
                .child
                .try_wait()
                .map_err(|e| RunError::Io(format!("waiting for member {}: {e}", running[i].k)))?;
            let Some(status) = status else {
                i += 1;
                continue;
            };
            let r = running.swap_remove(i);
            let secs = r.start.elapsed().as_secs_f64();
            let desc = sweep.describe(r.k);
            let log = log_path(out, r.k);
            match status.code() {
                Some(0) if is_complete(out, r.k) => {
                    report.ran += 1;
                    finished += 1;
                    say(format!("[{finished}/{total}] {desc} done in {secs:.1} s"));
                }
                Some(130) => {
                    report.unfinished += 1;
                    say(format!("{desc} interrupted after {secs:.1} s"));
                }
                code => {
                    let why = last_line(&log);
                    let code = code.map_or("a signal".to_string(), |c| format!("code {c}"));
                    let msg = format!("exit {code}: {why} (log: {})", log.display());
                    say(format!("{desc} failed: {msg}"));
                    report.failed.push((r.k, msg));
                    finished += 1;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    report.unfinished += pending.len();
    // Members left half-written by an interrupt keep no marker: they rerun next time.
    Ok(report)
}
