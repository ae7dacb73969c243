//! The `colony` command: parse arguments, run, print errors, exit with a code.

use clap::Parser;
use colony::engine::InterruptFlag;
use colony::run::{Overrides, RunError, RunOptions, run};
use colony::scenario::Scenario;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::time::Duration;

/// Grow colonies of rod-shaped bacteria from a scenario file and write CSV observables.
///
/// Exit codes: 0 done, 1 file error, 2 bad input, 3 the simulation failed
/// (output up to the failure is kept), 130 interrupted (the last frame is written).
#[derive(Parser, Debug)]
#[command(name = "colony", version, about, long_about)]
struct Cli {
    /// Scenario file (RON), e.g. scenarios/droplet.ron.
    #[arg(long, value_name = "FILE")]
    scenario: PathBuf,
    /// Output folder [default: runs/<scenario name>]. Must be empty or absent unless --force.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Overwrite the output of an earlier run in --out.
    #[arg(long)]
    force: bool,
    /// Run seed (replaces the file's `seed`).
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// Threads for the force kernel [default: all cores]. Results do not depend on it.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=1024))]
    threads: Option<u32>,
    /// Stop at this many cells (replaces the file's stop condition; combine with --until-time for whichever comes first).
    #[arg(long, value_name = "N")]
    until_cells: Option<usize>,
    /// Stop at this time in units of the division time T (replaces the file's stop condition).
    #[arg(long, value_name = "T")]
    until_time: Option<f64>,
    /// Print nothing but errors.
    #[arg(long, short)]
    quiet: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match execute(&cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("colony: error: {e}");
            ExitCode::from(e.exit_code() as u8)
        }
    }
}

fn execute(cli: &Cli) -> Result<ExitCode, RunError> {
    let registry = colony::plugins::registry();
    let mut scenario = Scenario::load(&cli.scenario, &registry)?;
    Overrides {
        seed: cli.seed,
        until_cells: cli.until_cells,
        until_time: cli.until_time,
    }
    .apply(&mut scenario)?;
    scenario.resolve()?;
    let out = cli.out.clone().unwrap_or_else(|| {
        let stem = cli
            .scenario
            .file_stem()
            .map_or("run".into(), |s| s.to_string_lossy().into_owned());
        PathBuf::from("runs").join(stem)
    });
    let threads = cli.threads.map_or_else(
        || std::thread::available_parallelism().map_or(1, |n| n.get()),
        |t| t as usize,
    );
    let interrupt = InterruptFlag::default();
    let flag = interrupt.0.clone();
    // A second Ctrl-C while the last frame is written is left to the default handler's effect: exit.
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    });
    let opts = RunOptions {
        out,
        force: cli.force,
        threads,
        progress: (!cli.quiet).then_some(Duration::from_secs(5)),
        interrupt,
    };
    let summary = run(&scenario, &opts)?;
    if !cli.quiet {
        let secs = summary.wall.as_secs_f64();
        eprintln!(
            "colony: {} at t/T = {:.4} with {} cells after {} steps in {:.1} s ({:.3e} cell-steps/s, {} threads); output in {}",
            if summary.interrupted {
                "interrupted"
            } else {
                "done"
            },
            summary.t_over_t,
            summary.cells,
            summary.steps,
            secs,
            summary.cell_steps as f64 / secs.max(1e-9),
            threads,
            summary.out.display()
        );
    }
    Ok(if summary.interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
    })
}
