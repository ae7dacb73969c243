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
    last: Instant,
    every: Duration,
    /// Where the run was [`RATE_WINDOW`] to twice that ago (at first, its
    /// start): the rates and the time left are measured from here.
    older: Mark,
    /// The newest mark, which becomes `older` once it is a window old.
    newer: Mark,
}

/// A point of the run: when, t/T, cells and steps.
#[derive(Clone, Copy, Debug)]
struct Mark {
    at: Instant,
    t_over_t: f64,
    n: usize,
    steps: u64,
}

/// The span over which the shown rates are measured (between one and two
/// of these), so that they follow a run whose steps get dearer as it grows.
pub const RATE_WINDOW: Duration = Duration::from_secs(10);

/// Seconds left until `stop`, from the run's progress over the last `secs`
/// seconds: from `from = (t/T, cells)` to `now = (t/T, cells)`.
///
/// The model: every cell costs the same per unit time, so the cost of a
/// stretch of the run is proportional to the cells times the time it
/// spans, and the colony keeps growing at its recent rate. Then a
/// cell-count stop is `secs × (c − n)/(n − n₀)` away (each new cell costs
/// as much as the recent ones did), and a time stop
/// `secs × n (e^{γ(τ − t)} − 1)/(n − n₀)` with `γ` the recent growth rate
/// per `T` (`secs × (τ − t)/(t − t₀)` for a colony that does not grow).
/// The nearer of the two; `None` when neither can be told yet.
pub fn time_left(stop: &StopSpec, secs: f64, from: (f64, usize), now: (f64, usize)) -> Option<f64> {
    let ((t0, n0), (t, n)) = (from, now);
    let span = t - t0;
    let grown = n.saturating_sub(n0) as f64;
    let by_cells = stop.cells.and_then(|c| {
        if n >= c {
            Some(0.0)
        } else {
            (grown > 0.0).then(|| secs * (c - n) as f64 / grown)
        }
    });
    let by_time = stop.time.and_then(|tau| {
        if t >= tau {
            Some(0.0)
        } else if grown > 0.0 && span > 0.0 {
            let gamma = (n as f64 / n0.max(1) as f64).ln() / span;
            Some(secs * n as f64 * ((gamma * (tau - t)).exp() - 1.0) / grown)
        } else {
            (span > 0.0).then(|| secs * (tau - t) / span)
        }
    });
    match (by_cells, by_time) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
    .filter(|s| s.is_finite())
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
        let start = Instant::now();
        let mark = Mark {
            at: start,
            t_over_t: 0.0,
            n: n0,
            steps: 0,
        };
        Self {
            mode,
            bar,
            stop,
            n0: n0.max(1),
            last: start,
            every: line_interval(),
            older: mark,
            newer: mark,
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

    /// The status text: t/T, N against the target, steps/s and T per wall
    /// minute over the last [`RATE_WINDOW`] or so, and the time left
    /// ([`time_left`]).
    pub fn message(&self, t_over_t: f64, n: usize, steps: u64) -> String {
        let base = self.older;
        let secs = base.at.elapsed().as_secs_f64().max(1e-9);
        let left = match time_left(&self.stop, secs, (base.t_over_t, base.n), (t_over_t, n)) {
            Some(s) => format!("{s:.0} s left"),
            None => "time left unknown".into(),
        };
        let target = self.stop.cells.map_or(String::new(), |c| format!("/{c}"));
        format!(
            "t/T = {t_over_t:.3}, N = {n}{target}, {:.3e} steps/s, {:.3} T per wall minute, {left}",
            steps.saturating_sub(base.steps) as f64 / secs,
            (t_over_t - base.t_over_t) / (secs / 60.0)
        )
    }

    /// Move the rate window on: the newest mark becomes the base once it is
    /// [`RATE_WINDOW`] old, and the run's state becomes the newest.
    fn observe(&mut self, t_over_t: f64, n: usize, steps: u64) {
        let now = Instant::now();
        if now.duration_since(self.newer.at) >= RATE_WINDOW {
            self.older = self.newer;
            self.newer = Mark {
                at: now,
                t_over_t,
                n,
                steps,
            };
        }
    }

    /// Show the state after a step (throttled).
    pub fn update(&mut self, t_over_t: f64, n: usize, steps: u64) {
        if self.mode != ProgressMode::Quiet {
            self.observe(t_over_t, n, steps);
        }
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

    #[test]
    fn time_left_follows_a_colony_whose_steps_get_dearer() {
        let cells = |c| StopSpec {
            cells: Some(c),
            time: None,
        };
        let time = |t| StopSpec {
            cells: None,
            time: Some(t),
        };
        // 1,000 → 2,000 cells in one T took 60 s; every cell costs the same,
        // so 2,000 → 4,000 takes 120 s and 4,000 → 8,000 240 s.
        let left = |stop: &StopSpec| time_left(stop, 60.0, (3.0, 1000), (4.0, 2000)).unwrap();
        assert!((left(&cells(8000)) - 360.0).abs() < 1e-9);
        assert!((left(&time(6.0)) - 360.0).abs() < 1e-9);
        // Both: the nearer stop.
        let both = StopSpec {
            cells: Some(4000),
            time: Some(6.0),
        };
        assert!((left(&both) - 120.0).abs() < 1e-9);
        // A colony that does not grow (passive rods): linear in time.
        let flat = time_left(&time(3.0), 10.0, (1.0, 500), (1.5, 500)).unwrap();
        assert!((flat - 30.0).abs() < 1e-9);
        // Done, and not yet known.
        assert_eq!(
            time_left(&cells(2000), 60.0, (3.0, 1000), (4.0, 2000)),
            Some(0.0)
        );
        assert_eq!(time_left(&cells(8000), 1.0, (0.0, 50), (0.0, 50)), None);
    }
}
