//! `uga sweep`: many runs of one curriculum (seeds x grid values), launched on this machine
//! or as a Slurm job array; `resume`, `status` and `run` (what every launcher runs) beside.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Subcommand;
use uga::sweep::local::{ChildOutcome, Event, LocalOptions};
use uga::sweep::slurm::SlurmOptions;
use uga::sweep::status::State;
use uga::sweep::{self as sweeps, GridAxis, Opened, RunOutcome, Sweep, SweepSpec};

use super::at_least_one;
use super::end::{STOP, install_signal_handlers, report_end, stopped};
use super::observe::LogLines;

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepArgs {
    #[command(subcommand)]
    action: Option<SweepAction>,
    #[command(flatten)]
    new: NewSweep,
}

#[derive(Subcommand)]
enum SweepAction {
    /// Continue a sweep's unfinished runs (running the first command again does the same).
    Resume {
        dir: PathBuf,
        #[command(flatten)]
        launch: LaunchArgs,
    },
    /// One line per run: state, progress, speed, latest mean return.
    Status { dir: PathBuf },
    /// Train or resume one run of a sweep: what every launcher runs.
    Run {
        dir: PathBuf,
        index: usize,
        /// Environment and learner threads (default: as the plan says, one per core).
        #[arg(long, value_parser = at_least_one)]
        threads: Option<usize>,
    },
}

#[derive(clap::Args)]
struct NewSweep {
    /// The curriculum every run trains.
    #[arg(required = true)]
    curriculum: Option<PathBuf>,
    /// The seeds every setting runs under: `0-4`, `0,3,7` (default: the curriculum's seed).
    #[arg(long, value_name = "SEEDS")]
    seeds: Option<String>,
    /// A key of the file and the values it takes; several --grid make their cartesian product.
    #[arg(long = "grid", value_name = "KEY=V1,V2")]
    grid: Vec<String>,
    /// Every run's plan, as `uga train` makes it.
    #[command(flatten)]
    plan: super::PlanArgs,
    /// The sweep's directory (default: checkpoints/<name>-sweep). Running the same command
    /// again continues the sweep in it.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Launch even if the runs at once are estimated not to fit in memory.
    #[arg(long)]
    ignore_memory: bool,
    #[command(flatten)]
    launch: LaunchArgs,
}

#[derive(clap::ValueEnum, Clone, Copy, PartialEq, Eq)]
enum Launcher {
    Local,
    Slurm,
}

/// Where and how a sweep's runs are launched.
#[derive(clap::Args, Clone)]
struct LaunchArgs {
    /// `local`: child processes on this machine; `slurm`: one array job through sbatch.
    #[arg(long, value_enum, default_value = "local")]
    launcher: Launcher,
    /// local: runs at once, sharing the cores evenly (default: one per core).
    #[arg(long, value_parser = at_least_one)]
    jobs: Option<usize>,
    /// slurm: the partition.
    #[arg(long)]
    partition: Option<String>,
    /// slurm: each task's time limit, HH:MM:SS; a task warned before it checkpoints and requeues.
    #[arg(long)]
    time: Option<String>,
    /// slurm: cores per task (its environment and learner threads).
    #[arg(long, default_value_t = 1, value_parser = at_least_one)]
    cpus_per_task: usize,
    /// slurm: memory per task, e.g. 8G.
    #[arg(long)]
    mem: Option<String>,
    /// slurm: generic resources per task, e.g. gpu:1 (with a cuda build and device = "cuda").
    #[arg(long)]
    gres: Option<String>,
    /// slurm: array tasks running at once.
    #[arg(long, value_parser = at_least_one)]
    max_parallel: Option<usize>,
    /// slurm: any other sbatch option, one `#SBATCH` line each: --sbatch-arg=--account=rl.
    #[arg(long = "sbatch-arg", value_name = "ARG", allow_hyphen_values = true)]
    sbatch_args: Vec<String>,
    /// slurm: seconds before the time limit that the task is told to checkpoint.
    #[arg(long, default_value_t = 120)]
    signal_lead: u32,
}

pub fn run(command: SweepArgs) -> anyhow::Result<ExitCode> {
    match command.action {
        Some(SweepAction::Resume { dir, launch }) => {
            let sweep = Sweep::open_required(&dir)?;
            println!("continuing sweep `{}` in {}", sweep.name, dir.display());
            launch_sweep(sweep, &launch)
        }
        Some(SweepAction::Status { dir }) => sweep_status(&dir),
        Some(SweepAction::Run { dir, index, threads }) => {
            install_signal_handlers();
            let result = sweeps::run_one(&dir, index, threads, &mut LogLines::new(), &STOP);
            let finished = match result {
                Ok(RunOutcome::AlreadyDone) => "had finished",
                _ => "finished",
            };
            report_end(
                result,
                &format!("run {index} of {} {finished}", dir.display()),
                &format!(
                    "run {index} interrupted; checkpoint written. The next launch resumes it (`uga sweep resume {}`)",
                    dir.display()
                ),
            )
        }
        None => new_sweep(command.new),
    }
}

fn new_sweep(args: NewSweep) -> anyhow::Result<ExitCode> {
    let curriculum = args.curriculum.expect("clap requires the curriculum");
    let absolute = std::path::absolute(&curriculum).unwrap_or(curriculum);
    let scale = args.plan.scale();
    let spec = SweepSpec {
        curriculum: absolute,
        seeds: args.seeds.map(|s| uga::run_dir::parse_seeds(&s)).transpose()?,
        grid: args.grid.iter().map(|g| GridAxis::parse(g)).collect::<Result<_, _>>()?,
        overrides: args.plan.overrides,
        scale,
        quick: args.plan.quick,
    };
    // Every run's plan is checked before anything is written.
    let (name, runs) = sweeps::expand(&spec)?;
    if !args.ignore_memory {
        let plans: Vec<&uga::curriculum::Plan> = runs.iter().map(|(_, p)| p).collect();
        let at_once = sweeps::Launcher::from(&args.launch).runs_at_once(runs.len());
        sweeps::check_memory(&plans, at_once)?;
    }
    let dir = args.out.unwrap_or_else(|| super::checkpoints_root().join(format!("{name}-sweep")));
    if args.launch.launcher == Launcher::Slurm {
        // Refused before the sweep directory exists: what the batch script could not carry.
        sweeps::slurm::check_options(&dir, &SlurmOptions::from(&args.launch))?;
    }
    let sweep = match Sweep::create_or_continue(&dir, &spec, &name, &runs)? {
        Opened::Created(s) => {
            println!("sweep `{name}`: {} runs -> {}", s.runs.len(), dir.display());
            for r in &s.runs {
                println!("  {:>3}  seed {:<4} {}", r.index, r.seed, r.setting_label());
            }
            s
        }
        Opened::Continued(s) => {
            println!(
                "sweep `{name}` in {}: {} of {} runs unfinished",
                dir.display(),
                s.unfinished().len(),
                s.runs.len()
            );
            s
        }
    };
    launch_sweep(sweep, &args.launch)
}

impl From<&LaunchArgs> for SlurmOptions {
    fn from(launch: &LaunchArgs) -> Self {
        SlurmOptions {
            partition: launch.partition.clone(),
            time: launch.time.clone(),
            cpus_per_task: launch.cpus_per_task,
            mem: launch.mem.clone(),
            gres: launch.gres.clone(),
            max_parallel: launch.max_parallel,
            extra: launch.sbatch_args.clone(),
            signal_lead_s: launch.signal_lead,
        }
    }
}

impl From<&LaunchArgs> for sweeps::Launcher {
    fn from(launch: &LaunchArgs) -> Self {
        match launch.launcher {
            Launcher::Local => Self::Local { jobs: launch.jobs },
            Launcher::Slurm => Self::Slurm,
        }
    }
}

fn launch_sweep(mut sweep: Sweep, launch: &LaunchArgs) -> anyhow::Result<ExitCode> {
    let left = sweep.unfinished();
    if left.is_empty() {
        println!("every run has finished; `uga report {}` aggregates them", sweep.path.display());
        return Ok(ExitCode::SUCCESS);
    }
    let program = std::env::current_exe()?;
    if launch.launcher == Launcher::Slurm {
        let options = SlurmOptions::from(launch);
        let (script, job) = sweeps::slurm::submit(&mut sweep, &options, &program)?;
        println!("{}:\n{script}", sweep.path.join("sweep.sbatch").display());
        println!(
            "submitted job {job}: {} array tasks; follow with `uga sweep status {}`",
            left.len(),
            sweep.path.display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    let options = LocalOptions::for_machine(launch.jobs, left.len());
    println!(
        "{} runs, {} at a time, {} thread(s) each; logs in {}",
        left.len(),
        options.jobs,
        options.threads,
        sweep.path.join("logs").display()
    );
    sweep.record_launch("local", None, left)?;
    install_signal_handlers();
    let mut on_event = |e: Event| match e {
        Event::Started { index, log } => {
            eprintln!("run {index} started (log {})", log.display())
        }
        Event::Finished { index, outcome, log } => match outcome {
            ChildOutcome::Done => eprintln!("run {index} done"),
            ChildOutcome::Interrupted => {
                eprintln!("run {index} interrupted; checkpoint written")
            }
            ChildOutcome::Failed(code) => eprintln!(
                "run {index} failed ({}); see {}",
                code.map_or("killed by a signal".into(), |c| format!("exit {c}")),
                log.display()
            ),
        },
    };
    let summary = sweeps::local::launch(&sweep, &program, options, &mut on_event, &STOP)?;
    if stopped() {
        eprintln!(
            "interrupted; checkpoints written. Continue with:\n  uga sweep resume {}",
            sweep.path.display()
        );
        return Ok(ExitCode::from(130));
    }
    if !summary.failed.is_empty() {
        let list: Vec<String> =
            summary.failed.iter().map(|(i, log)| format!("run {i} ({})", log.display())).collect();
        anyhow::bail!(
            "{} of {} runs failed: {}\n  the others are done; fix the cause and `uga sweep resume {}` retries the failed ones",
            summary.failed.len(),
            sweep.runs.len(),
            list.join(", "),
            sweep.path.display()
        );
    }
    println!(
        "sweep finished: {}; `uga report {}` aggregates it",
        sweep.path.display(),
        sweep.path.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn sweep_status(dir: &Path) -> anyhow::Result<ExitCode> {
    let sweep = Sweep::open_required(dir)?;
    let statuses = sweeps::status::read(&sweep);
    println!(
        "{:>3}  {:<11} {:>5} {:>8} {:>9}  {:<5} setting",
        "run", "state", "done", "steps/s", "return", "seed"
    );
    for (s, r) in statuses.iter().zip(&sweep.runs) {
        let done = s.done.map_or("-".into(), |d| format!("{:.0}%", d * 100.0));
        let sps = s.steps_per_s.map_or("-".into(), |x| format!("{x:.0}"));
        let ret = s.mean_return.map_or("-".into(), |x| format!("{x:.2}"));
        println!(
            "{:>3}  {:<11} {done:>5} {sps:>8} {ret:>9}  {:<5} {}",
            s.index,
            s.state.name(),
            r.seed,
            r.setting_label()
        );
        if let Some(e) = &s.error {
            println!("     {}", e.lines().next().unwrap_or_default());
        }
    }
    let count = |st| statuses.iter().filter(|s| s.state == st).count();
    println!(
        "{} runs: {} done, {} running, {} pending, {} interrupted, {} failed",
        statuses.len(),
        count(State::Done),
        count(State::Running),
        count(State::Pending),
        count(State::Interrupted),
        count(State::Failed)
    );
    if let Some(job) = sweep.launches.iter().rev().find_map(|l| l.job_id.clone()) {
        println!("latest Slurm job: {job} (squeue -j {job})");
    }
    Ok(ExitCode::SUCCESS)
}
