//! `lf`: the command-line face of the engine. Every command prints the adapter it runs on.

mod average;
mod bench;
mod chart;
mod compare;
mod fixture;
mod generate;
mod import;
mod rollout;
mod train;
mod validate;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use lf_gpu::{AdapterChoice, Gpu};

/// Where the workspace keeps its files, for defaults that work from a clean clone.
pub fn workspace_path(rel: &str) -> PathBuf {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .nth(2);
    root.expect("crates/cli lies two levels below the workspace root")
        .join(rel)
}

#[derive(Parser)]
#[command(
    name = "lf",
    version,
    about = "Learned Lagrangian fluids on any wgpu adapter"
)]
struct Cli {
    /// Adapter: auto (a GPU if present, else software), gpu, software, or a name substring.
    #[arg(long, global = true, env = "LF_ADAPTER")]
    adapter: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Roll a scene out with a model and write an MCAP file (opens in Foxglove).
    Rollout(rollout::Args),
    /// Milliseconds per network step, side by side with Open3D's CConv ops.
    Bench(bench::Args),
    /// Roll out a reference fixture and compare it frame by frame.
    Compare(compare::Args),
    /// Simulate N random scenes with DFSPH and write a training dataset (MCAP per scene).
    Generate(Box<generate::Args>),
    /// Convert another tool's particle files (SPlisHSPlasH VTK, partio BGEO, CConv
    /// msgpack) into one dataset file (MCAP).
    Import(import::Args),
    /// Train the network on a dataset (resumes the run directory's checkpoint).
    Train(train::TrainArgs),
    /// The paper's metrics of a model on a dataset, as JSON.
    Eval(train::EvalArgs),
    /// One model from the mean of a run's checkpoints' weights (weight averaging).
    Average(average::Args),
    /// Physical validation of the DFSPH ground truth (dam break, example vs SPlisHSPlasH).
    Validate(validate::Args),
    /// Wall seconds per simulated second of our DFSPH and SPlisHSPlasH's on a scene.
    BenchSph(validate::BenchArgs),
    /// Speed against accuracy of DFSPH settings and networks on one scene, charted
    /// (chart.json, chart.csv, chart.svg).
    Chart(chart::Args),
    /// List the adapters wgpu can see.
    Adapters,
}

pub type CliResult = Result<(), String>;

/// Opens the adapter the user asked for and says which one it is.
pub fn open_gpu(adapter: Option<&str>) -> Result<Gpu, String> {
    let gpu = Gpu::new(&AdapterChoice::resolve(adapter)).map_err(|e| e.to_string())?;
    eprintln!("adapter: {}", gpu.describe());
    Ok(gpu)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let adapter = cli.adapter.as_deref();
    let result = match cli.command {
        Command::Rollout(a) => rollout::run(adapter, a),
        Command::Bench(a) => bench::run(adapter, a),
        Command::Compare(a) => compare::run(adapter, a),
        Command::Generate(a) => generate::run(adapter, *a),
        Command::Import(a) => import::run(a),
        Command::Train(a) => train::train(adapter, a),
        Command::Eval(a) => train::eval(adapter, a),
        Command::Average(a) => average::run(a),
        Command::Validate(a) => validate::run(adapter, a),
        Command::BenchSph(a) => validate::bench(adapter, a),
        Command::Chart(a) => chart::run(adapter, a),
        Command::Adapters => list_adapters(),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn list_adapters() -> CliResult {
    let adapters = lf_gpu::list_adapters();
    if adapters.is_empty() {
        return Err(
            "wgpu sees no adapter; install a Vulkan driver (Debian: mesa-vulkan-drivers)".into(),
        );
    }
    adapters.iter().for_each(|a| println!("{a}"));
    Ok(())
}
