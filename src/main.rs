//! The `colony` command: parse arguments, run, print errors, exit with a code.

use clap::Parser;
use colony::engine::InterruptFlag;
use colony::run::{Overrides, RunError, RunOptions, run};
use colony::scenario::{Scenario, StepperSpec};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;

/// Grow colonies of rod-shaped bacteria from a scenario file and write CSV observables.
///
/// Exit codes: 0 done, 1 an output file could not be written, 2 bad input
/// (including a scenario file that cannot be read), 3 the simulation failed
/// (output up to the failure is kept), 130 interrupted (the last frame is written).
#[derive(Parser, Debug)]
#[command(
    name = "colony",
    version,
    about,
    long_about,
    after_long_help = colony::measure::MEASUREMENTS_HELP,
    subcommand_negates_reqs = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// Scenario file (RON), e.g. scenarios/droplet.ron.
    #[arg(long, value_name = "FILE", required = true)]
    scenario: Option<PathBuf>,
    /// Output folder [default: runs/<scenario name>]. Must be empty or absent unless --force.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Overwrite the output of an earlier run in --out.
    #[arg(long)]
    force: bool,
    /// Run seed (replaces the file's `seed`).
    #[arg(long, value_name = "N")]
    seed: Option<u64>,
    /// Threads for the step and for the correlation measurement's pair count [default: all cores]. Results do not depend on it.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=1024))]
    threads: Option<u32>,
    /// Stop at this many cells (replaces the file's stop condition; combine with --until-time for whichever comes first).
    #[arg(long, value_name = "N")]
    until_cells: Option<usize>,
    /// Stop at this time in units of the division time T (replaces the file's stop condition).
    #[arg(long, value_name = "T", allow_negative_numbers = true)]
    until_time: Option<f64>,
    /// Time-stepping method, replacing the file's (which to use: README.md,
    /// "Choosing a stepper").
    #[arg(long, value_name = "NAME", value_parser = stepper_names())]
    stepper: Option<String>,
    /// Step size in time units (the paper's is 0.005; the first step of an
    /// adaptive method), replacing the file's.
    #[arg(long, value_name = "X")]
    dt: Option<f64>,
    /// Local error tolerance of an adaptive stepper, in d per step (default
    /// 1e-6 for adaptive-heun, 1e-5 for adaptive-rkc, 1e-6 for adaptive-rkc1
    /// and adaptive-backward-euler; 1e-2 is adaptive-rkc1's and adaptive-rkc's
    /// fast setting for colonies).
    #[arg(long, value_name = "X")]
    tolerance: Option<f64>,
    /// How adaptive-rkc and adaptive-rkc1 reduce the cells' local errors to
    /// the one number they hold below the tolerance: rms (root mean square
    /// over the cells, the default), max (the largest: every cell's error
    /// is bounded) or population-rms (each population's root mean square,
    /// the largest: a small population counts as much as a large one).
    #[arg(long, value_name = "NORM", value_parser = colony::integrate::ErrorNorm::NAMES)]
    error_norm: Option<String>,
    /// Print nothing but errors.
    #[arg(long, short, global = true)]
    quiet: bool,
}

#[derive(clap::Subcommand, Debug)]
enum Command {
    /// Measure cell-steps per second of a full step at several colony sizes
    /// and thread counts, with the time split by stage (see BENCHMARKS.md).
    /// The colony is grown first, 40× faster than the paper's: about 9 s to
    /// 1,000 cells and 90 s to 5,000 on two cores, longer for 25,000.
    Bench {
        /// Colony sizes to time, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1000,10000,25000")]
        cells: Vec<usize>,
        /// Thread counts to time, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
        /// Least number of timed steps per measurement.
        #[arg(long, default_value_t = 20)]
        min_steps: u64,
        /// Least wall seconds per measurement: the timed steps and the bare
        /// kernel's evaluations between them (with --caches cold the
        /// untimed emptying of the caches counts toward it too).
        #[arg(long, default_value_t = 3.0)]
        min_seconds: f64,
        /// Steppers to time, comma-separated `name:dt` (names: euler, heun,
        /// rkc, adaptive-heun, adaptive-rkc, adaptive-rkc1, backward-euler,
        /// adaptive-backward-euler; an adaptive method's dt is its first
        /// step, and `name:dt:tolerance` sets its tolerance).
        #[arg(long, value_delimiter = ',', default_value = "euler:0.005")]
        steppers: Vec<String>,
        /// Take the colonies from a finished run's snapshots instead of
        /// growing them: for each of --cells, the first snapshot with at
        /// least that many cells (grow the run at the paper's rate, e.g.
        /// `colony --scenario scenarios/droplet.ron --stepper adaptive-rkc`,
        /// for the paper's contact density at every size; `--stepper rkc
        /// --dt 0.8` is faster but stops on the step guard near 3,000 cells).
        /// They are stepped under a run's default step guard, as in a run
        /// (grown colonies under one opened to 5 d).
        #[arg(long, value_name = "RUN_DIR")]
        from: Option<PathBuf>,
        /// With --from: reach sizes beyond the run's largest snapshot with
        /// copies of it side by side (separate colonies 10 d apart), for
        /// the cost per step against N up to 10^5-10^6 cells.
        #[arg(long, requires = "from")]
        tile: bool,
        /// Orders of the cells in the ECS tables to time, comma-separated:
        /// `spatial` (a run's: kept in the neighbour list's order, see
        /// BENCHMARKS.md, session 21) and `spawn` (the order they were
        /// spawned in, as before).
        #[arg(long, value_delimiter = ',', default_value = "spatial")]
        cell_order: Vec<CellOrderArg>,
        /// What the caches hold when each timed step starts, comma-separated:
        /// `warm` (what the last step left, as in a run) and `cold` (every
        /// thread has just read and written twice the last-level cache,
        /// not timed): cold, the cost per cell-step against N is the work's,
        /// without the small colonies' advantage of fitting in cache.
        #[arg(long, value_delimiter = ',', default_value = "warm")]
        caches: Vec<CachesArg>,
        /// With more than one thread: also time the same colony on one
        /// thread, in blocks of steps between the row's own, and write the
        /// row's cell-steps per second over those in `speedup`, and the bare
        /// kernel's one-thread time over the row's in `kernel_speedup` (timed
        /// through the same seconds of a shared machine, as
        /// `full_over_kernel` is). The row's own steps get about a fifth
        /// of --min-seconds on two threads.
        #[arg(long)]
        speedup: bool,
    },
    /// Run a sweep: every member of a sweep file (a base scenario, the
    /// settings to vary and the seeds), here or as a Slurm job array.
    /// Complete members are skipped, so running it again resumes.
    Sweep(SweepArgs),
    /// Merge a sweep's members: mean and standard error over seeds of every
    /// observable, per parameter set and time, and the paper's summary fits.
    Collect(CollectArgs),
    /// Speed against accuracy of every stepper on one scenario: a converged
    /// reference (Heun at the scenario's step, checked against Heun at twice
    /// it), the seed-to-seed spread of the observables, and each method over
    /// a ladder of steps or tolerances, all stopped at the same t/T. Writes
    /// accuracy.csv and band.csv (and each run under OUT/runs/).
    Accuracy {
        /// Scenario file (RON).
        #[arg(long, value_name = "FILE")]
        scenario: PathBuf,
        /// Output folder [default: runs/accuracy_<scenario name>].
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Replace an earlier comparison in --out.
        #[arg(long)]
        force: bool,
        /// Go on with an earlier comparison in --out (one that was
        /// interrupted, or is extended with more seeds or rungs): a run whose
        /// folder under OUT/runs/ holds a completed run with the same
        /// resolved settings is read back (its wall time included) instead
        /// of repeated; every other run is run, replacing what its folder
        /// holds.
        #[arg(long, conflicts_with = "force")]
        resume: bool,
        /// t/T at which every run stops and is compared.
        #[arg(long, default_value_t = 1.0, value_name = "T")]
        until_time: f64,
        /// Seed of the comparison [default: the scenario's]; the band adds seed+1, seed+2, ...
        #[arg(long, value_name = "N")]
        seed: Option<u64>,
        /// Seeds of the seed-to-seed band, the comparison's own included.
        #[arg(long, default_value_t = 3, value_name = "N")]
        band_seeds: usize,
        /// Seeds of every ladder rung (1: the comparison's seed only). With
        /// more, each rung also runs at the band's seeds and ensemble.csv
        /// compares its mean observables with the reference's (the bias
        /// and its standard error), which is what stays meaningful past the
        /// first division times, where single runs diverge chaotically.
        #[arg(long, default_value_t = 1, value_name = "N")]
        ladder_seeds: usize,
        /// Reference method. A ladder rung with the reference's method and
        /// step reuses the reference's runs instead of repeating them.
        #[arg(long, default_value = "heun", value_parser = ["euler", "heun", "rkc"])]
        reference: String,
        /// Reference step [default: the scenario's].
        #[arg(long, value_name = "X")]
        reference_dt: Option<f64>,
        /// Methods of the ladder, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "euler,heun,rkc,adaptive-heun,adaptive-rkc,adaptive-rkc1",
              value_parser = stepper_names())]
        methods: Vec<String>,
        /// Steps of euler [default: 1, 2, 4, 8 × the scenario's].
        #[arg(long, value_delimiter = ',', value_name = "DTS")]
        euler_dt: Vec<f64>,
        /// Steps of heun [default: 2, 4, 8 × the scenario's].
        #[arg(long, value_delimiter = ',', value_name = "DTS")]
        heun_dt: Vec<f64>,
        /// Steps of rkc [default: 10, 40, 160, 640 × the scenario's].
        #[arg(long, value_delimiter = ',', value_name = "DTS")]
        rkc_dt: Vec<f64>,
        /// Tolerances of adaptive-heun in d per step [default: 1e-3, 1e-4, 1e-5].
        #[arg(long, value_delimiter = ',', value_name = "TOLS")]
        adaptive_tolerance: Vec<f64>,
        /// Tolerances of adaptive-rkc in d per step [default: 3e-2, 1e-2, 1e-3, 1e-5 (the default)].
        #[arg(long, value_delimiter = ',', value_name = "TOLS")]
        rkc_tolerance: Vec<f64>,
        /// Tolerances of adaptive-rkc1 in d per step [default: 3e-2, 1e-2, 1e-3].
        #[arg(long, value_delimiter = ',', value_name = "TOLS")]
        rkc1_tolerance: Vec<f64>,
        /// Steps of backward-euler [default: 400, 1600 × the scenario's] (only with
        /// --methods naming it).
        #[arg(long, value_delimiter = ',', value_name = "DTS")]
        implicit_dt: Vec<f64>,
        /// Tolerances of adaptive-backward-euler in d per step [default: 1e-2, 1e-3]
        /// (only with --methods naming it).
        #[arg(long, value_delimiter = ',', value_name = "TOLS")]
        implicit_tolerance: Vec<f64>,
        /// Error norm of the ladder's adaptive-rkc and adaptive-rkc1 rungs
        /// (see --error-norm); with max or population-rms the rungs are named
        /// with it (adaptive-rkc-max, adaptive-rkc1-population-rms) in the
        /// tables, charts and run folders.
        #[arg(long, value_name = "NORM", default_value = "rms", value_parser = colony::integrate::ErrorNorm::NAMES)]
        rkc_error_norm: String,
        /// Force-kernel threads of each run [default: all cores].
        #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=1024))]
        threads: Option<u32>,
    },
    /// The largest stable step of each stepper (loosest tolerance of the
    /// adaptive one) against aspect ratio and colony size: one-population
    /// colonies are grown with rkc, and each method is probed from their
    /// snapshots with steps doubling until the step guard trips. Writes
    /// stability.csv. About a minute per aspect ratio at the default sizes.
    Stability {
        /// Output folder [default: runs/stability].
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Replace an earlier result in --out.
        #[arg(long)]
        force: bool,
        /// Aspect ratios, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "2,5,10,15")]
        aspect_ratios: Vec<f64>,
        /// Colony sizes (cells) at which to probe, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "100,400")]
        sizes: Vec<usize>,
        /// Methods, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "euler,heun,rkc,adaptive-heun,adaptive-rkc,adaptive-rkc1",
              value_parser = stepper_names())]
        methods: Vec<String>,
        /// Steps of each probe.
        #[arg(long, default_value_t = 100, value_name = "N")]
        probe_steps: u64,
        /// RKC step that grows the colonies.
        #[arg(long, default_value_t = 0.2, value_name = "X")]
        grow_dt: f64,
        /// Threads per run [default: all cores].
        #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=1024))]
        threads: Option<u32>,
    },
    /// Lineage analyses of a finished run, from its snapshots: ancestor
    /// trajectories of chosen final cells (positions, distance to the
    /// boundary, local radial order through time; paper Fig. 3C-D) and the
    /// probability that peripheral vs bulk cells descend from a lineage with
    /// s_r above a threshold for two division times (Fig. 4G). Writes
    /// trajectories.csv and radial_history.csv into RUN_DIR/lineage.
    Lineage {
        /// Output folder of a finished run.
        #[arg(value_name = "RUN_DIR")]
        run: PathBuf,
        /// Final cells to trace, by id, comma-separated [default: a random sample].
        #[arg(long, value_delimiter = ',', value_name = "IDS")]
        cells: Vec<u64>,
        /// Random final cells to trace from the periphery and from the bulk, each.
        #[arg(long, default_value_t = 10, value_name = "N")]
        sample: usize,
        /// Seed of the random samples.
        #[arg(long, default_value_t = 1, value_name = "N")]
        seed: u64,
        /// Local radial order above which a lineage counts as radially aligned.
        #[arg(
            long,
            default_value_t = 0.8,
            allow_negative_numbers = true,
            value_name = "S"
        )]
        threshold: f64,
        /// How long, in division times, the lineage must stay above the threshold.
        #[arg(long, default_value_t = 2.0, value_name = "T")]
        window: f64,
        /// Most bulk cells drawn for the radial history (the paper's 1000).
        #[arg(long, default_value_t = 1000, value_name = "N")]
        bulk_sample: usize,
        /// Periphery width in d [default: the run's periphery width, or 5].
        #[arg(long, value_name = "W")]
        width: Option<f64>,
        /// Alpha radius in d [default: the run's, or 7.69].
        #[arg(long, value_name = "R")]
        alpha_radius: Option<f64>,
        /// Output folder [default: RUN_DIR/lineage].
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Keep descendants of cells that were peripheral at the first
        /// snapshot in the radial history (the paper leaves them out; in a
        /// 50-cell droplet that is nearly every cell).
        #[arg(long)]
        keep_initial_periphery: bool,
    },
    /// Draw a snapshot of a finished run: every cell a capsule of its true
    /// size, coloured by population or by a numeric snapshot column, with a
    /// colour bar or legend, a scale bar in d, and t/T and N.
    Render {
        /// The run's output folder.
        dir: PathBuf,
        /// Frame index K of snapshots/frame_K.csv [default: the last snapshot].
        #[arg(long, value_name = "K")]
        frame: Option<u64>,
        #[command(flatten)]
        look: Look,
        /// Picture file, .png or .svg [default: DIR/pictures/frame_KKKKK_<color-by>.png].
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
    /// Draw the time-series plots of a run from its observables.csv, against
    /// t/T: N (log axis), periphery fractions, radial order, heterozygosity,
    /// nematic order, tracer depth, each when its columns exist.
    Plot {
        /// The run's output folder.
        dir: PathBuf,
        /// Folder for the plots [default: DIR/plots].
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Formats to write.
        #[arg(long, value_delimiter = ',', default_value = "png,svg", value_parser = ["png", "svg"])]
        format: Vec<String>,
    },
    /// Draw every snapshot of a run as numbered PNGs in DIR/movie/<color-by>/
    /// and, when ffmpeg is on the PATH, DIR/movie/<color-by>.mp4.
    Movie {
        /// The run's output folder.
        dir: PathBuf,
        #[command(flatten)]
        look: Look,
        /// Frames per second of the MP4.
        #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=240))]
        fps: u32,
        /// Draw every frame at the last frame's scale (the colony grows on
        /// screen) instead of filling each frame.
        #[arg(long)]
        fixed_view: bool,
    },
}

#[derive(clap::Args, Debug)]
struct SweepArgs {
    /// Sweep file (RON), e.g. sweeps/smoke.ron.
    file: PathBuf,
    /// Output folder [default: runs/<sweep file name>]; on a shared file system for --slurm.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Members run at once [default: one per core].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=4096))]
    jobs: Option<u32>,
    /// Force-kernel threads per member.
    #[arg(long, value_name = "N", default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=1024))]
    threads: u32,
    /// Print the members (index, seed, parameter values) and exit.
    #[arg(long, conflicts_with_all = ["member", "array_task", "slurm"])]
    list: bool,
    /// Run only member K, in this process (what each local worker and Slurm task does).
    #[arg(long, value_name = "K", conflicts_with_all = ["array_task", "slurm"])]
    member: Option<usize>,
    /// Run the member named by SLURM_ARRAY_TASK_ID (the line the sbatch script runs).
    #[arg(long, conflicts_with = "slurm")]
    array_task: bool,
    /// Write DIR/sweep.sbatch, a Slurm job array of the unfinished members, instead of running.
    #[arg(long)]
    slurm: bool,
    /// Submit the script with sbatch.
    #[arg(long, requires = "slurm")]
    submit: bool,
    /// Slurm time limit per member, e.g. 24:00:00.
    #[arg(long, value_name = "LIMIT", requires = "slurm")]
    time: Option<String>,
    /// Slurm memory per member, e.g. 2G.
    #[arg(long, value_name = "SIZE", requires = "slurm")]
    mem: Option<String>,
    /// Slurm partition.
    #[arg(long, value_name = "NAME", requires = "slurm")]
    partition: Option<String>,
    /// Slurm account.
    #[arg(long, value_name = "NAME", requires = "slurm")]
    account: Option<String>,
    /// Slurm job name [default: colony-<sweep file name>].
    #[arg(long, value_name = "NAME", requires = "slurm")]
    job_name: Option<String>,
    /// Most array tasks running at once (sbatch --array=…%N).
    #[arg(long, value_name = "N", requires = "slurm")]
    max_running: Option<usize>,
    /// A further #SBATCH line, as given, e.g. --sbatch-option=--qos=long (repeatable).
    #[arg(
        long,
        value_name = "OPTION",
        requires = "slurm",
        allow_hyphen_values = true
    )]
    sbatch_option: Vec<String>,
}

#[derive(clap::Args, Debug)]
struct CollectArgs {
    /// A sweep's output folder.
    dir: PathBuf,
    /// Where the merged CSV files (and plots) go [default: DIR/collected].
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Time (t/T) of the periphery fit; default: each member's last frame.
    #[arg(long, value_name = "T")]
    at: Option<f64>,
}

/// How a snapshot picture looks.
#[derive(clap::Args, Debug)]
struct Look {
    /// Colour cells by `population` or a numeric snapshot column: s_r
    /// (blue-red over [-1, 1]), h0 (over [0, 1]), peripheral (two colours),
    /// or any other (over its range).
    #[arg(long, value_name = "X", default_value = "population")]
    color_by: String,
    /// Width and height in pixels.
    #[arg(long, value_name = "PX", default_value_t = colony::render::DEFAULT_SIZE, value_parser = clap::value_parser!(u32).range(16..=16384))]
    size: u32,
    /// Population colours, replacing the run's, e.g. A=#4f8fd0,B=#8c562d.
    #[arg(long, value_name = "POP=#RRGGBB,...")]
    colors: Option<String>,
    /// Colour range LOW,HIGH of a numeric column.
    #[arg(long, value_name = "LOW,HIGH", allow_hyphen_values = true)]
    range: Option<String>,
}

impl Look {
    fn options(&self) -> Result<colony::render::RenderOptions, RunError> {
        let colors = match &self.colors {
            Some(c) => colony::render::parse_colors(c)
                .map_err(|e| RunError::Input(format!("--colors: {e}")))?,
            None => Vec::new(),
        };
        let range = match &self.range {
            Some(r) => {
                let bad = || {
                    RunError::Input(format!(
                        "--range {r}: write LOW,HIGH with LOW < HIGH, e.g. -1,1"
                    ))
                };
                let (lo, hi) = r.split_once(',').ok_or_else(bad)?;
                let (lo, hi): (f64, f64) = (
                    lo.trim().parse().map_err(|_| bad())?,
                    hi.trim().parse().map_err(|_| bad())?,
                );
                if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                    return Err(bad());
                }
                Some((lo, hi))
            }
            None => None,
        };
        Ok(colony::render::RenderOptions {
            color_by: colony::render::ColorBy::parse(&self.color_by),
            size: self.size,
            colors,
            range,
        })
    }
}

/// A wall time for a message: one decimal from 1 s, three below (a short
/// run does not read "0.0 s").
fn seconds(s: f64) -> String {
    if s < 1.0 {
        format!("{s:.3}")
    } else {
        format!("{s:.1}")
    }
}

/// The stepper names `--stepper`, `--methods` and their lists accept: those
/// of [`StepperSpec::NAMES`], each with its line, which `--help` shows.
fn stepper_names() -> clap::builder::PossibleValuesParser {
    clap::builder::PossibleValuesParser::new(
        StepperSpec::NAMES.map(|(name, line)| clap::builder::PossibleValue::new(name).help(line)),
    )
}

/// Buffers of 1 MiB or more are mapped from the system, and handed back to
/// it when freed. glibc starts with that rule at 128 KiB, but raises the
/// threshold to the size of every mapped buffer that is freed: once the ECS
/// columns have grown a few times (each growth frees the old column) and a
/// frame's measurements have freed their arrays, later buffers come from
/// the heap, and freed ones stay resident. Fixing the threshold took peak
/// RSS at 10⁵ cells with the paper's measurements from 106 to 94 MB
/// (BENCHMARKS.md). 1 MiB rather than 128 KiB so that the neighbour list's
/// rebuild scratch does not fault fresh pages at every rebuild up to about
/// 20,000 cells. A `MALLOC_MMAP_THRESHOLD_` in the environment wins.
fn map_large_buffers() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    if std::env::var_os("MALLOC_MMAP_THRESHOLD_").is_none() {
        // SAFETY: mallopt only sets an allocator parameter; it is called
        // before any other thread exists.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 20);
        }
    }
}

fn main() -> ExitCode {
    map_large_buffers();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            // --help and --version.
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            // One paragraph, like every other input error.
            let text = e.render().to_string();
            let first = text
                .lines()
                .next()
                .unwrap_or("")
                .trim_start_matches("error: ");
            eprintln!("colony: error: {first} (see colony --help)");
            return ExitCode::from(2);
        }
    };
    let result = match &cli.command {
        Some(Command::Bench {
            cells,
            threads,
            min_steps,
            min_seconds,
            steppers,
            from,
            tile,
            cell_order,
            caches,
            speedup,
        }) => bench(
            cells,
            threads,
            (*min_steps, *min_seconds),
            steppers,
            (from.as_deref(), *tile),
            (cell_order, caches, *speedup),
            cli.quiet,
        ),
        Some(Command::Sweep(args)) => sweep(args, cli.quiet),
        Some(Command::Collect(args)) => collect(args, cli.quiet),
        Some(Command::Accuracy {
            scenario,
            out,
            force,
            resume,
            until_time,
            seed,
            band_seeds,
            ladder_seeds,
            reference,
            reference_dt,
            methods,
            euler_dt,
            heun_dt,
            rkc_dt,
            adaptive_tolerance,
            rkc_tolerance,
            rkc1_tolerance,
            implicit_dt,
            implicit_tolerance,
            rkc_error_norm,
            threads,
        }) => accuracy(AccuracyArgs {
            scenario,
            out,
            force: *force,
            resume: *resume,
            until_time: *until_time,
            seed: *seed,
            band_seeds: *band_seeds,
            ladder_seeds: *ladder_seeds,
            reference,
            reference_dt: *reference_dt,
            methods,
            lists: [
                euler_dt,
                heun_dt,
                rkc_dt,
                adaptive_tolerance,
                rkc_tolerance,
                rkc1_tolerance,
                implicit_dt,
                implicit_tolerance,
            ],
            rkc_norm: parse_norm(rkc_error_norm),
            threads: *threads,
            quiet: cli.quiet,
        }),
        Some(Command::Stability {
            out,
            force,
            aspect_ratios,
            sizes,
            methods,
            probe_steps,
            grow_dt,
            threads,
        }) => {
            let opts = colony::stability::StabilityOptions {
                out: out
                    .clone()
                    .unwrap_or_else(|| PathBuf::from("runs/stability")),
                force: *force,
                aspect_ratios: aspect_ratios.clone(),
                sizes: sizes.clone(),
                methods: methods.clone(),
                probe_steps: *probe_steps,
                grow_dt: *grow_dt,
                threads: threads.map_or_else(
                    || std::thread::available_parallelism().map_or(1, |n| n.get()),
                    |t| t as usize,
                ),
                verbose: !cli.quiet,
            };
            colony::stability::probe(&colony::plugins::registry(), &opts).map(|_| {
                if !cli.quiet {
                    eprintln!("colony stability: output in {}", opts.out.display());
                }
                ExitCode::SUCCESS
            })
        }
        Some(Command::Lineage {
            run,
            cells,
            sample,
            seed,
            threshold,
            window,
            bulk_sample,
            width,
            alpha_radius,
            out,
            keep_initial_periphery,
        }) => lineage(
            run,
            &colony::lineage::LineageOptions {
                cells: cells.clone(),
                sample: *sample,
                seed: *seed,
                threshold: *threshold,
                window: *window,
                bulk_sample: *bulk_sample,
                width: *width,
                alpha_radius: *alpha_radius,
                out: out.clone(),
                keep_initial_periphery: *keep_initial_periphery,
            },
            cli.quiet,
        ),
        Some(Command::Render {
            dir,
            frame,
            look,
            out,
        }) => look.options().and_then(|o| {
            let path = colony::render::render_command(dir, *frame, out.as_deref(), &o)?;
            if !cli.quiet {
                eprintln!("colony: wrote {}", path.display());
            }
            Ok(ExitCode::SUCCESS)
        }),
        Some(Command::Plot { dir, out, format }) => plot(dir, out.as_deref(), format, cli.quiet),
        Some(Command::Movie {
            dir,
            look,
            fps,
            fixed_view,
        }) => look.options().and_then(|o| {
            let m = colony::render::movie_command(dir, &o, *fps, *fixed_view)?;
            if !cli.quiet {
                eprintln!(
                    "colony: wrote {} frames into {}",
                    m.frames,
                    m.frames_dir.display()
                );
                if let Some(mp4) = &m.mp4 {
                    eprintln!("colony: wrote {}", mp4.display());
                }
            }
            if let Some(note) = &m.note {
                eprintln!("colony: {note}");
            }
            Ok(ExitCode::SUCCESS)
        }),
        None => execute(&cli),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("colony: error: {e}");
            ExitCode::from(e.exit_code() as u8)
        }
    }
}

/// `colony bench --caches`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum CachesArg {
    /// What the last step left there, as in a run.
    Warm,
    /// Emptied before each timed step.
    Cold,
}

/// `colony bench --cell-order`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum CellOrderArg {
    /// Kept in the neighbour list's order.
    Spatial,
    /// In the order they were spawned.
    Spawn,
}

fn bench(
    cells: &[usize],
    threads: &[usize],
    (min_steps, min_seconds): (u64, f64),
    steppers: &[String],
    (from, tile): (Option<&std::path::Path>, bool),
    (orders, caches, speedup): (&[CellOrderArg], &[CachesArg], bool),
    quiet: bool,
) -> Result<ExitCode, RunError> {
    let say = |m: &str| {
        if !quiet {
            eprintln!("colony bench: {m}");
        }
    };
    let mut specs = Vec::new();
    for s in steppers {
        // name:dt, or name:dt:tolerance for an adaptive method.
        let parts: Vec<&str> = s.split(':').collect();
        let number = |v: &str| {
            v.parse::<f64>()
                .ok()
                .filter(|v: &f64| v.is_finite() && *v > 0.0)
        };
        let spec = match parts[..] {
            [name, dt] => number(dt)
                .and_then(|dt| colony::scenario::StepperSpec::from_name(name, dt, None)),
            [name, dt, tol] if name.starts_with("adaptive-") => number(dt)
                .zip(number(tol))
                .and_then(|(dt, tol)| {
                    colony::scenario::StepperSpec::from_name(name, dt, Some(tol))
                }),
            _ => None,
        }
        .ok_or_else(|| {
            RunError::Input(format!(
                "bench: --steppers {s:?}: write name:dt (name:dt:tolerance for an adaptive method), e.g. euler:0.005, rkc:0.2 or adaptive-rkc:0.005:1e-2"
            ))
        })?;
        specs.push(spec);
    }
    let mut sizes = cells.to_vec();
    sizes.sort_unstable();
    sizes.dedup();
    let least = if from.is_some() { 1 } else { 51 };
    if sizes.is_empty() || sizes[0] < least || threads.contains(&0) {
        return Err(RunError::Input(
            "bench: --cells must list sizes above 50 (the droplet's start) and --threads counts of at least 1".into(),
        ));
    }
    let colonies = match from {
        Some(run) => colony::bench::colonies_from(run, &sizes, tile)?
            .into_iter()
            .map(|(colony, what)| {
                say(&what);
                colony
            })
            .collect(),
        None => {
            let grow_threads = threads.iter().copied().max().unwrap_or(1);
            colony::bench::grow_colonies(&sizes, grow_threads, |m| say(m))?
        }
    };
    say(&format!(
        "the contact kernel runs {} lanes of f64 on this CPU (COLONY_VECTOR_WIDTH=2|4 lowers it)",
        colony::contact_batch::vector_width()
    ));
    println!("{}", colony::bench::BENCH_HEADER);
    for cells in &colonies {
        for &t in threads {
            for &order in orders {
                for &cache in caches {
                    for spec in &specs {
                        let spatial = order == CellOrderArg::Spatial;
                        let cache = match cache {
                            CachesArg::Warm => colony::bench::Caches::Warm,
                            CachesArg::Cold => colony::bench::Caches::Cold,
                        };
                        let row = colony::bench::time_steps(
                            cells,
                            spec,
                            t,
                            (spatial, cache, speedup),
                            (min_steps, min_seconds),
                        )?;
                        println!("{}", row.csv());
                    }
                }
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

struct AccuracyArgs<'a> {
    scenario: &'a PathBuf,
    out: &'a Option<PathBuf>,
    force: bool,
    resume: bool,
    until_time: f64,
    seed: Option<u64>,
    band_seeds: usize,
    ladder_seeds: usize,
    reference: &'a str,
    reference_dt: Option<f64>,
    methods: &'a [String],
    /// Per stepper of `StepperSpec::NAMES`, in its order: the steps of a
    /// fixed-step method, the tolerances of an adaptive one.
    lists: [&'a Vec<f64>; StepperSpec::NAMES.len()],
    /// The error norm of the adaptive-rkc and adaptive-rkc1 rungs.
    rkc_norm: colony::integrate::ErrorNorm,
    threads: Option<u32>,
    quiet: bool,
}

fn accuracy(a: AccuracyArgs) -> Result<ExitCode, RunError> {
    use colony::accuracy::{AccuracyOptions, Rung, compare, default_ladder};
    let registry = colony::plugins::registry();
    let dt0 = Scenario::load(a.scenario, &registry)?.settings.stepper.dt();
    let mut ladder: Vec<Rung> = default_ladder(dt0)
        .into_iter()
        .filter(|r| a.methods.contains(&r.method))
        .collect();
    // `lists` is in the order of StepperSpec::NAMES.
    for (method, list) in StepperSpec::NAMES.iter().map(|(n, _)| n).zip(a.lists) {
        if list.is_empty() {
            continue;
        }
        if let Some(bad) = list.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
            return Err(RunError::Input(format!(
                "accuracy: the steps and tolerances of {method} must be finite numbers > 0 (got {bad})"
            )));
        }
        ladder.retain(|r| r.method != *method);
        if a.methods.iter().any(|m| m == method) {
            let adaptive = method.starts_with("adaptive-");
            ladder.extend(list.iter().map(|&v| Rung {
                method: method.to_string(),
                dt: Some(if adaptive { dt0 } else { v }),
                tolerance: adaptive.then_some(v),
            }));
        }
    }
    for r in ladder
        .iter_mut()
        .filter(|r| colony::accuracy::NORMED_METHODS.contains(&r.method.as_str()))
    {
        r.method = colony::accuracy::normed_method(&r.method, a.rkc_norm);
    }
    let out = a.out.clone().unwrap_or_else(|| {
        let stem = a
            .scenario
            .file_stem()
            .map_or("run".into(), |s| s.to_string_lossy().into_owned());
        PathBuf::from("runs").join(format!("accuracy_{stem}"))
    });
    let interrupt = InterruptFlag::default();
    let flag = interrupt.0.clone();
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    });
    let opts = AccuracyOptions {
        out: out.clone(),
        force: a.force,
        resume: a.resume,
        until_time: a.until_time,
        seed: a.seed,
        band_seeds: a.band_seeds,
        ladder_seeds: a.ladder_seeds,
        reference: Some(Rung {
            method: a.reference.to_string(),
            dt: Some(a.reference_dt.unwrap_or(dt0)),
            tolerance: None,
        }),
        ladder: Some(ladder),
        threads: a.threads.map_or_else(
            || std::thread::available_parallelism().map_or(1, |n| n.get()),
            |t| t as usize,
        ),
        verbose: !a.quiet,
        interrupt,
    };
    let interrupted = opts.interrupt.0.clone();
    match compare(a.scenario, &registry, &opts) {
        Err(_) if interrupted.load(Ordering::SeqCst) => {
            eprintln!(
                "colony accuracy: interrupted; the finished runs are in {}",
                out.join("runs").display()
            );
            return Ok(ExitCode::from(130));
        }
        r => r?,
    };
    if !a.quiet {
        eprintln!("colony accuracy: output in {}", out.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn lineage(
    run: &std::path::Path,
    opts: &colony::lineage::LineageOptions,
    quiet: bool,
) -> Result<ExitCode, RunError> {
    let s = colony::lineage::analyse(run, opts)?;
    if !quiet {
        if s.excluded > 0 {
            eprintln!(
                "colony lineage: {} final cells left out of the radial history: they descend from cells peripheral at the first snapshot (--keep-initial-periphery keeps them)",
                s.excluded
            );
        }
        for (group, n, radial) in &s.radial {
            eprintln!(
                "colony lineage: {group}: {radial} of {n} cells descend from a radially aligned lineage"
            );
        }
        eprintln!(
            "colony lineage: {} snapshot frames, {} cells traced; output in {}",
            s.frames,
            s.traced,
            s.out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn plot(
    dir: &std::path::Path,
    out: Option<&std::path::Path>,
    format: &[String],
    quiet: bool,
) -> Result<ExitCode, RunError> {
    let formats: Vec<colony::draw::Format> = format
        .iter()
        .map(|f| match f.as_str() {
            "svg" => colony::draw::Format::Svg,
            _ => colony::draw::Format::Png,
        })
        .collect();
    let files = colony::plot::plot_run(dir, out, &formats)?;
    if !quiet {
        for f in files {
            eprintln!("colony: wrote {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// The norm named `name` (clap has checked it is one of
/// [`colony::integrate::ErrorNorm::name`]'s).
fn parse_norm(name: &str) -> colony::integrate::ErrorNorm {
    colony::integrate::ErrorNorm::from_name(name).unwrap_or_default()
}

fn execute(cli: &Cli) -> Result<ExitCode, RunError> {
    let registry = colony::plugins::registry();
    let path = cli
        .scenario
        .as_ref()
        .ok_or_else(|| RunError::Input("--scenario FILE is required".into()))?;
    let mut scenario = Scenario::load(path, &registry)?;
    Overrides {
        seed: cli.seed,
        until_cells: cli.until_cells,
        until_time: cli.until_time,
        stepper: cli.stepper.clone(),
        dt: cli.dt,
        tolerance: cli.tolerance,
        error_norm: cli.error_norm.as_deref().map(parse_norm),
    }
    .apply(&mut scenario)?;
    scenario.resolve()?;
    let out = cli.out.clone().unwrap_or_else(|| {
        let stem = path
            .file_stem()
            .map_or("run".into(), |s| s.to_string_lossy().into_owned());
        PathBuf::from("runs").join(stem)
    });
    let threads = cli.threads.map_or_else(
        || std::thread::available_parallelism().map_or(1, |n| n.get()),
        |t| t as usize,
    );
    let interrupt = interrupt_on_ctrl_c();
    let opts = RunOptions {
        out,
        force: cli.force,
        threads,
        progress: colony::progress::ProgressMode::detect(cli.quiet),
        interrupt,
    };
    let summary = run(&mut scenario, &opts)?;
    if scenario.settings.output.plots {
        let files = colony::plot::plot_run(
            &summary.out,
            None,
            &[colony::draw::Format::Png, colony::draw::Format::Svg],
        )?;
        if !cli.quiet {
            eprintln!(
                "colony: wrote {} plots into {}",
                files.len(),
                summary.out.join("plots").display()
            );
        }
    }
    if !cli.quiet {
        let secs = summary.wall.as_secs_f64();
        eprintln!(
            "colony: {} at t/T = {:.4} with {} cells after {} steps{} in {} s ({:.3e} cell-steps/s, {} thread{}); output in {}",
            if summary.interrupted {
                "interrupted"
            } else {
                "done"
            },
            summary.t_over_t,
            summary.cells,
            summary.steps,
            step_limits(&summary.step_counts, summary.steps),
            seconds(secs),
            summary.cell_steps as f64 / secs.max(1e-9),
            threads,
            if threads == 1 { "" } else { "s" },
            summary.out.display()
        );
    }
    Ok(if summary.interrupted {
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
    })
}

/// What set the run's steps, for its closing line: empty when nothing but
/// the method did (a fixed step), else the shares that ended on a frame or
/// a division and that the step guard held (`timing.csv` has them per
/// frame), so a user sees what a tighter or looser tolerance would change.
/// `steps` is every step of the run.
fn step_limits(counts: &colony::engine::StepCounts, steps: u64) -> String {
    if counts.landed + counts.guard_limited == 0 {
        return String::new();
    }
    let share = |k: u64| 100.0 * k as f64 / steps.max(1) as f64;
    format!(
        " ({:.0} % ended on a division or frame, {:.0} % held to the step guard)",
        share(counts.landed),
        share(counts.guard_limited)
    )
}

/// Ctrl-C for a run: the first sets `flag` (the run writes its last frame
/// and stops), a second exits at once.
fn interrupt_on_ctrl_c() -> InterruptFlag {
    let interrupt = InterruptFlag::default();
    let flag = interrupt.0.clone();
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    });
    interrupt
}

fn sweep(args: &SweepArgs, quiet: bool) -> Result<ExitCode, RunError> {
    use colony::sweep::{MemberOutcome, Sweep, local, slurm};
    let registry = colony::plugins::registry();
    let sweep = Sweep::load(&args.file, &registry)?;
    let out = args.out.clone().unwrap_or_else(|| {
        let stem = args
            .file
            .file_stem()
            .map_or("sweep".into(), |s| s.to_string_lossy().into_owned());
        PathBuf::from("runs").join(stem)
    });
    if args.list {
        let mut w = csv::Writer::from_writer(std::io::stdout());
        let mut header = vec!["member".to_string(), "seed".into()];
        header.extend(sweep.params.iter().map(|p| p.name.clone()));
        let _ = w.write_record(&header);
        for m in &sweep.members {
            let mut rec = vec![m.index.to_string(), m.seed.to_string()];
            rec.extend(m.values.iter().cloned());
            let _ = w.write_record(&rec);
        }
        let _ = w.flush();
        return Ok(ExitCode::SUCCESS);
    }
    let exe = std::env::current_exe()
        .map_err(|e| RunError::Io(format!("finding the colony binary: {e}")))?;
    let threads = args.threads as usize;
    let member = if args.array_task {
        Some(slurm::array_task_id()?)
    } else {
        args.member
    };
    if let Some(k) = member {
        sweep.ensure_plan(&out)?;
        let opts = RunOptions {
            out: out.clone(),
            force: false,
            threads,
            progress: colony::progress::ProgressMode::detect(quiet),
            interrupt: interrupt_on_ctrl_c(),
        };
        let desc = if k < sweep.members.len() {
            sweep.describe(k)
        } else {
            format!("member {k}")
        };
        let say = |m: String| {
            if !quiet {
                eprintln!("colony sweep: {m}");
            }
        };
        return match colony::sweep::run_member(&sweep, &out, k, &registry, opts)? {
            MemberOutcome::AlreadyComplete => {
                say(format!("{desc} is already complete; nothing to do"));
                Ok(ExitCode::SUCCESS)
            }
            MemberOutcome::Complete(s) => {
                say(format!(
                    "{desc} done at t/T = {:.4} with {} cells after {} steps in {} s; output in {}",
                    s.t_over_t,
                    s.cells,
                    s.steps,
                    seconds(s.wall.as_secs_f64()),
                    s.out.display()
                ));
                Ok(ExitCode::SUCCESS)
            }
            MemberOutcome::Interrupted(s) => {
                say(format!(
                    "{desc} interrupted at t/T = {:.4}; it reruns from the start next time",
                    s.t_over_t
                ));
                Ok(ExitCode::from(130))
            }
        };
    }
    if args.slurm {
        let opts = slurm::SlurmOptions {
            job_name: args.job_name.clone(),
            time: args.time.clone(),
            mem: args.mem.clone(),
            partition: args.partition.clone(),
            account: args.account.clone(),
            max_running: args.max_running,
            threads,
            extra: args.sbatch_option.clone(),
        };
        let Some((script, tasks)) = slurm::write_script(&sweep, &args.file, &out, &exe, &opts)?
        else {
            if !quiet {
                eprintln!(
                    "colony sweep: all {} members are complete; nothing to submit. Next: colony collect {}",
                    sweep.members.len(),
                    out.display()
                );
            }
            return Ok(ExitCode::SUCCESS);
        };
        if args.submit {
            let id = slurm::submit(&script)?;
            println!("{id}");
            if !quiet {
                eprintln!(
                    "colony sweep: submitted job array {id} ({tasks} of {} members) from {}; when it is done: colony collect {}",
                    sweep.members.len(),
                    script.display(),
                    out.display()
                );
            }
        } else if !quiet {
            eprintln!(
                "colony sweep: wrote {} ({tasks} of {} members); submit it with: sbatch {}",
                script.display(),
                sweep.members.len(),
                script.display()
            );
        }
        return Ok(ExitCode::SUCCESS);
    }
    let presses = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let counter = presses.clone();
    let _ = ctrlc::set_handler(move || {
        counter.fetch_add(1, Ordering::SeqCst);
    });
    let opts = local::LocalOptions {
        jobs: args.jobs.map_or_else(
            || std::thread::available_parallelism().map_or(1, |n| n.get()),
            |j| j as usize,
        ),
        threads,
        quiet,
        exe,
        interrupts: presses,
    };
    let report = local::run_local(&sweep, &args.file, &out, &opts)?;
    if !quiet {
        eprintln!(
            "colony sweep: {} members: {} ran now, {} were complete, {} failed, {} unfinished; output in {}{}",
            report.total,
            report.ran,
            report.skipped,
            report.failed.len(),
            report.unfinished,
            out.display(),
            if report.failed.is_empty() && report.unfinished == 0 {
                format!("; next: colony collect {}", out.display())
            } else {
                String::new()
            }
        );
    }
    if !report.failed.is_empty() {
        let mut ks: Vec<usize> = report.failed.iter().map(|f| f.0).collect();
        ks.sort_unstable();
        let list: Vec<String> = ks.iter().map(|k| k.to_string()).collect();
        let why = if quiet {
            // The per-member messages were not printed: give the first.
            format!("; the first: {}", report.failed[0].1)
        } else {
            " (messages above)".to_string()
        };
        return Err(RunError::Simulation(format!(
            "{} of {} members failed: {}{why}; their logs are in {}; running the same command again retries them",
            report.failed.len(),
            report.total,
            list.join(", "),
            out.join("logs").display()
        )));
    }
    Ok(if report.interrupted || report.unfinished > 0 {
        if !quiet {
            eprintln!("colony sweep: interrupted; run the same command again to resume");
        }
        ExitCode::from(130)
    } else {
        ExitCode::SUCCESS
    })
}

fn collect(args: &CollectArgs, quiet: bool) -> Result<ExitCode, RunError> {
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.dir.join("collected"));
    let report = colony::collect::collect(&args.dir, &out, args.at)?;
    if !quiet {
        for line in &report.notes {
            eprintln!("colony collect: {line}");
        }
        eprintln!(
            "colony collect: {} members in {} parameter sets; wrote {} into {}",
            report.members,
            report.groups,
            report.files.join(", "),
            out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
