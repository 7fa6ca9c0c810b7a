//! `lf`: the command-line face of the engine. Every command prints the adapter it runs on.

mod auto;
mod average;
mod bench;
mod chart;
mod compare;
mod dataset_merge;
mod design;
mod fixture;
mod generate;
mod import;
mod import_model;
mod interaction;
mod live;
mod peer;
mod ranks;
mod render;
mod rollout;
mod shard;
mod train;
mod train_dmcf;
mod train_gns;
mod validate;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use lf_gpu::{AdapterChoice, Gpu};

/// Environment variable naming the project's root (the folder holding `assets/`), for an
/// installed `lf` run outside a checkout.
pub const HOME_ENV: &str = "LF_HOME";

/// `rel` under the project's root, for the defaults of flags: `$LF_HOME` when set, else
/// the nearest folder at or above the working directory that holds `assets/scenes/`, else
/// the working directory itself (a missing default is then named in its error). Found at
/// run time, so an installed binary carries no path of the machine that built it.
pub fn workspace_path(rel: &str) -> PathBuf {
    let root = std::env::var_os(HOME_ENV).map(PathBuf::from).or_else(|| {
        let cwd = std::env::current_dir().ok()?;
        cwd.ancestors()
            .find(|d| d.join("assets/scenes").is_dir())
            .map(std::path::Path::to_path_buf)
    });
    root.unwrap_or_default().join(rel)
}

/// One example per command, for `lf --help`.
const EXAMPLES: &str = "\
Examples (from a checkout; elsewhere set LF_HOME to one):
  lf rollout --scene assets/scenes/dam_break.json --frames 100 --out out/dam.mcap
  lf rollout --scene assets/scenes/emitter.json --method auto --tolerance 0.03 --out out/em.mcap
  lf render --rollout out/dam.mcap --out out/frames --every 5 --apng out/dam.png
  lf generate --out data --scenes 20 --validation 2 --seconds 2
  lf generate --out shards/0 --shard 0/4 --scenes 20 --seconds 2   (then: lf dataset merge data shards/*)
  lf import --format vtk --from run/vtk --out data/imported.mcap
  lf import-model --from pretrained_model_weights.pt --out cconv.safetensors
  lf train --data data --out runs/small --preset small --iterations 1000
  lf eval --model runs/small/model.safetensors --data data --out eval.json
  lf average runs/small/a.safetensors runs/small/b.safetensors --out mean.safetensors
  lf validate dam-break
  lf bench --peer-python target/peers-venv/bin/python
  lf bench-sph --seconds 0.5
  lf chart --seconds 1 --out out/chart
  lf suite --models assets/models/cconv_small.safetensors --out out/suite
  lf compare --steps 50
  lf interaction nbody --iterations 2000 --out out/interaction
  lf design assets/design/direct.json --out out/design --cem
  lf adapters
Each command's options: lf <command> --help";

#[derive(Parser)]
#[command(
    name = "lf",
    version,
    about = "Learned Lagrangian fluids on any wgpu adapter",
    after_help = EXAMPLES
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
    /// Draw a rollout's frames as PNG files (and an animated PNG) on the adapter.
    Render(render::Args),
    /// Milliseconds per network step, side by side with Open3D's CConv ops.
    Bench(bench::Args),
    /// Roll out a reference fixture and compare it frame by frame.
    Compare(compare::Args),
    /// Simulate N random scenes with DFSPH and write a training dataset (MCAP per scene).
    Generate(Box<generate::Args>),
    /// Dataset directories: `merge OUT SHARD_DIR...` joins `generate --shard` directories.
    Dataset(dataset_merge::Args),
    /// Convert another tool's particle files (SPlisHSPlasH VTK, partio BGEO, CConv
    /// msgpack) into one dataset file (MCAP).
    Import(import::Args),
    /// Convert a published network's checkpoint (PyTorch .pt, TensorFlow ckpt) into a
    /// model file (safetensors) for --model.
    ImportModel(import_model::Args),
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
    /// Every method on the fixed scene suite until its end or failure, several seeds each
    /// (suite.json, suite.csv, survival and front charts); resumes into --out.
    Suite(chart::suite::Args),
    /// Interaction Networks on the paper's systems (nbody, balls, string): generate, train
    /// the IN and its baselines, print the rollout MSE table.
    Interaction(interaction::Args),
    /// Inverse design through differentiable rollouts: shape an obstacle or identify a
    /// fluid's initial state by Adam (or CEM) on the learned simulator, checked in DFSPH.
    Design(design::Args),
    /// List the adapters wgpu can see.
    Adapters,
}

/// A command's error: any crate's typed error (through `?`) or a message in words;
/// `main` prints it as `error: {e}`.
pub type CliError = Box<dyn std::error::Error + Send + Sync>;

pub type CliResult<T = ()> = Result<T, CliError>;

/// Writes an output file through the engine's one atomic writer (lf_data::atomic).
pub fn atomic_write(path: &std::path::Path, bytes: &[u8]) -> CliResult {
    Ok(lf_data::atomic::write(path, bytes)?)
}

/// Refuses a flag's default file that is not there with how to point at one: an
/// installed `lf` run outside a checkout finds the project's files through `LF_HOME`.
pub fn check_default(path: &std::path::Path, default: &std::path::Path, flag: &str) -> CliResult {
    if path != default || path.exists() || std::env::var_os(HOME_ENV).is_some() {
        return Ok(());
    }
    Err(format!(
        "{}: no such file; {flag}'s default is the project's file, found from a checkout of \
         lfluids (run inside it) or from ${HOME_ENV} (set it to the checkout); or pass {flag}",
        path.display()
    )
    .into())
}

/// Loads a scene for a command: refused above `particles_max` (estimated before
/// sampling), a progress bar while a large one samples, a warning when it has no walls.
pub fn load_scene(path: &std::path::Path, particles_max: usize) -> CliResult<lf_scene::Scene> {
    if particles_max == 0 {
        return Err("--particles-max: expected at least 1".into());
    }
    let bar = indicatif::ProgressBar::hidden();
    let mut progress = |done: usize, total: usize| {
        if bar.is_hidden() {
            bar.set_draw_target(indicatif::ProgressDrawTarget::stderr());
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "sampling the scene {bar:30} ~{pos}/{len} particles [{elapsed}]",
                )
                .expect("valid template"),
            );
        }
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    };
    let opts = lf_scene::LoadOptions {
        particles_max,
        progress: Some(&mut progress),
    };
    let scene = lf_scene::Scene::load_with(path, opts)?;
    bar.finish_and_clear();
    if scene.walls.is_empty() {
        eprintln!(
            "warning: {} has no walls: nothing contains the fluid, and every particle \
             counts as outside the container",
            path.display()
        );
    }
    Ok(scene)
}

/// Refuses a scene sampled at another particle radius than the model was trained at: the
/// network's filters are sized by its radius, so it would run on particles it never saw.
pub fn scene_fits_model(
    scene: &lf_scene::Scene,
    net: &dyn lf_sim::Network,
    model: &std::path::Path,
) -> CliResult {
    let (s, m) = (scene.particle_radius as f32, net.particle_radius());
    if s != m {
        return Err(format!(
            "{}: particle_radius is {s} m, but the model {} was trained at {m} m; set the \
             scene's particle_radius to {m} or use a model trained at {s} m",
            scene.file.display(),
            model.display()
        )
        .into());
    }
    Ok(())
}

/// Opens the adapter the user asked for and says which one it is.
pub fn open_gpu(adapter: Option<&str>) -> CliResult<Gpu> {
    let gpu = Gpu::new(&AdapterChoice::resolve(adapter))?;
    eprintln!("adapter: {}", gpu.describe());
    Ok(gpu)
}

/// Mesa's Vulkan loader opens libwayland-client, which prints "XDG_RUNTIME_DIR is invalid
/// or not set in the environment" (twice) when the variable is unset or not an absolute
/// path: words a user reads as the engine's error. Compute never presents, so any absolute
/// directory quiets it; a valid one (a desktop session's) is left as it is.
fn quiet_wayland_runtime_dir() {
    let valid =
        std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| std::path::Path::new(&d).is_absolute());
    if !valid {
        // SAFETY: called first thing in `main`, before any thread exists that could read
        // the environment concurrently.
        unsafe { std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir()) };
    }
}

fn main() -> ExitCode {
    quiet_wayland_runtime_dir();
    let cli = Cli::parse();
    let adapter = cli.adapter.as_deref();
    let result = match cli.command {
        Command::Rollout(a) => rollout::run(adapter, a),
        Command::Render(a) => render::run(adapter, a),
        Command::Bench(a) => bench::run(adapter, a),
        Command::Compare(a) => compare::run(adapter, a),
        Command::Generate(a) => generate::run(adapter, *a),
        Command::Dataset(a) => dataset_merge::run(a),
        Command::Import(a) => import::run(a),
        Command::ImportModel(a) => import_model::run(a),
        Command::Train(a) => train::train(adapter, a),
        Command::Eval(a) => train::eval(adapter, a),
        Command::Average(a) => average::run(a),
        Command::Validate(a) => validate::run(adapter, a),
        Command::BenchSph(a) => validate::bench(adapter, a),
        Command::Chart(a) => chart::run(adapter, a),
        Command::Suite(a) => chart::suite::run(adapter, a),
        Command::Interaction(a) => interaction::run(adapter, a),
        Command::Design(a) => design::run(a),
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
