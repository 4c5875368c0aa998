//! The `faultmargin` command line: parses the arguments and hands each subcommand to its front
//! end under `src/cli/`. Errors become one message on stderr and an exit code (see
//! [`cli::EXIT_CODES`]).

mod cli;

use clap::{Parser, Subcommand};
use faultmargin::Error;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "faultmargin",
    version,
    about = "Forecasts the failure margin of a fluid-injected fault",
    long_about = cli::PHYSICS,
    after_help = cli::EXIT_CODES
)]
struct Cli {
    /// No progress line on stderr for long steps (it is also off when stderr is not a terminal).
    #[arg(long, global = true)]
    no_progress: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    Simulate(cli::simulate::SimulateArgs),
    Sweep(cli::sweep::SweepArgs),
    /// Campaigns: many coupled runs in a folder that resumes, merges and runs on Slurm.
    Campaign {
        #[command(subcommand)]
        command: cli::campaign::CampaignCommand,
    },
    Calibrate(cli::calibrate::CalibrateArgs),
    Pfail(cli::pfail::PfailArgs),
    Profile(cli::profile::ProfileArgs),
    Forecast(cli::forecast::ForecastArgs),
    Plan(cli::plan::PlanArgs),
    /// Benchmarks: measured speed (and error) of the models; the live node's latency and rate.
    Bench {
        #[command(subcommand)]
        which: cli::bench::BenchCommand,
    },
    Scene(cli::scene::SceneCmdArgs),
    /// The MCAP audit log: verify, recover, show.
    Audit {
        #[command(subcommand)]
        command: cli::audit::AuditCommand,
    },
    Replay(cli::replay::ReplayArgs),
    #[cfg(feature = "ros")]
    Node(cli::node::NodeCmdArgs),
    #[cfg(feature = "ros")]
    #[command(hide = true)]
    DemoSource(cli::node::DemoSourceArgs),
}

fn run(command: Command) -> Result<(), Error> {
    match command {
        Command::Simulate(a) => cli::simulate::run(&a),
        Command::Sweep(a) => cli::sweep::run(&a),
        Command::Campaign { command } => cli::campaign::run(command),
        Command::Calibrate(a) => cli::calibrate::run(&a),
        Command::Pfail(a) => cli::pfail::run(&a),
        Command::Profile(a) => cli::profile::run(&a),
        Command::Forecast(a) => cli::forecast::run(&a),
        Command::Plan(a) => cli::plan::run(&a),
        Command::Bench { which } => cli::bench::run(which),
        Command::Scene(a) => cli::scene::run(&a),
        Command::Audit { command } => cli::audit::run(command),
        Command::Replay(a) => cli::replay::run(&a),
        #[cfg(feature = "ros")]
        Command::Node(a) => cli::node::run(&a),
        #[cfg(feature = "ros")]
        Command::DemoSource(a) => cli::node::demo_source(&a),
    }
}

fn main() -> ExitCode {
    // A closed pipe (`faultmargin plan | head`) should end the program quietly, as for any Unix
    // tool, not panic inside println!: restore the default SIGPIPE action Rust replaces.
    #[cfg(unix)]
    // SAFETY: setting a signal disposition to SIG_DFL at start-up, before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // Usage errors exit 2 and --help / --version exit 0 (clap's `Error::exit`).
    let cli = cli::parse::<Cli>().unwrap_or_else(|e| e.exit());
    cli::progress::set_quiet(cli.no_progress);
    match run(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
