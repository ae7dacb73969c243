//! Progress of a run on stderr: a live bar on a terminal, a plain line every
//! few seconds otherwise (CI, Slurm, a redirect: never control codes), or
//! nothing with `--quiet`.

use crate::scenario::StopSpec;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// How progress is shown.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProgressMode {
    /// A live bar (stderr is a terminal).
    Bar,
    /// A plain line every few seconds.
    Lines,
    /// Nothing.
    Quiet,
}

impl ProgressMode {
    /// A bar when stderr is a terminal, plain lines otherwise; `Quiet` if `quiet`.
    pub fn detect(quiet: bool) -> Self {
        if quiet {
            ProgressMode::Quiet
        } else if std::io::stderr().is_terminal() {
            ProgressMode::Bar
        } else {
            ProgressMode::Lines
        }
    }
}

/// Default time between plain progress lines.
pub const LINE_INTERVAL: Duration = Duration::from_secs(5);

/// Time between plain progress lines: `COLONY_PROGRESS_SECONDS` if set (a
/// batch job may want fewer lines, a test more), else [`LINE_INTERVAL`].
pub fn line_interval() -> Duration {
    std::env::var("COLONY_PROGRESS_SECONDS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s >= 0.0)
        .map_or(LINE_INTERVAL, Duration::from_secs_f64)
}

/// The progress display of one run.
pub struct Progress {
    mode: ProgressMode,
    bar: Option<ProgressBar>,
    stop: StopSpec,
    n0: usize,
    start: Instant,
    last: Instant,
    every: Duration,
}

impl Progress {
    /// Progress towards `stop` from `n0` cells.
    pub fn new(mode: ProgressMode, stop: StopSpec, n0: usize) -> Self {
        let bar = (mode == ProgressMode::Bar).then(|| {
            let bar = ProgressBar::with_draw_target(Some(1000), ProgressDrawTarget::stderr());
            bar.set_style(
                ProgressStyle::with_template("{bar:32} {percent:>3}% {msg}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            bar
        });
        Self {
            mode,
            bar,
            stop,
            n0: n0.max(1),
            start: Instant::now(),
            last: Instant::now(),
            every: line_interval(),
        }
    }

    /// Fraction done: the larger of the time fraction and the cell-count
    /// fraction (on a log scale, as colonies grow exponentially).
    pub fn fraction(&self, t_over_t: f64, n: usize) -> f64 {
        let by_time = self.stop.time.map_or(0.0, |t| t_over_t / t);
        let by_cells = self.stop.cells.map_or(0.0, |c| {
            if c as f64 > self.n0 as f64 {
                ((n as f64 / self.n0 as f64).ln() / (c as f64 / self.n0 as f64).ln()).max(0.0)
            } else {
                1.0
            }
        });
        by_time.max(by_cells).clamp(0.0, 1.0)
    }

    /// The status text: t/T, N against the target, steps/s, T per wall minute, time left.
    pub fn message(&self, t_over_t: f64, n: usize, steps: u64) -> String {
        let secs = self.start.elapsed().as_secs_f64().max(1e-9);
        let f = self.fraction(t_over_t, n);
        let left = if f > 0.0 {
            format!("{:.0} s left", secs * (1.0 - f) / f)
        } else {
            "time left unknown".into()
        };
        let target = self.stop.cells.map_or(String::new(), |c| format!("/{c}"));
        format!(
            "t/T = {t_over_t:.3}, N = {n}{target}, {:.3e} steps/s, {:.3} T per wall minute, {left}",
            steps as f64 / secs,
            t_over_t / (secs / 60.0)
        )
    }

    /// Show the state after a step (throttled).
    pub fn update(&mut self, t_over_t: f64, n: usize, steps: u64) {
        match self.mode {
            ProgressMode::Quiet => {}
            ProgressMode::Bar => {
                if self.last.elapsed() >= Duration::from_millis(200)
                    && let Some(bar) = &self.bar
                {
                    self.last = Instant::now();
                    bar.set_position((1000.0 * self.fraction(t_over_t, n)) as u64);
                    bar.set_message(self.message(t_over_t, n, steps));
                }
            }
            ProgressMode::Lines => {
                if self.last.elapsed() >= self.every {
                    self.last = Instant::now();
                    eprintln!("colony: {}", self.message(t_over_t, n, steps));
                }
            }
        }
    }

    /// Remove the bar (the summary line follows).
    pub fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fraction_follows_time_or_log_cell_count() {
        let p = Progress::new(
            ProgressMode::Quiet,
            StopSpec {
                cells: Some(800),
                time: None,
            },
            50,
        );
        // 50 → 800 is 4 doublings; 200 cells is 2 of them.
        assert!((p.fraction(0.0, 200) - 0.5).abs() < 1e-12);
        let p = Progress::new(
            ProgressMode::Quiet,
            StopSpec {
                cells: None,
                time: Some(2.0),
            },
            50,
        );
        assert!((p.fraction(0.5, 10_000) - 0.25).abs() < 1e-12);
        assert!(p.message(0.5, 60, 100).contains("t/T = 0.500, N = 60"));
    }
}
