//! `cargo xtask <job>`: the project's set-up and jobs, so a fresh machine needs one command.
//!
//! - `cargo xtask test`: make sure a Vulkan adapter exists (installs Debian's
//!   mesa-vulkan-drivers for the software adapter when there is none and we are root),
//!   then run the whole test suite.
//! - `cargo xtask rollout [ARGS]`: the same set-up, then `lf rollout ARGS` in release mode.
//! - `cargo xtask bench [ARGS]`: the engine's benchmark side by side with the peers
//!   (Open3D's CConv ops via `../shared/peers`), whose Python venv it creates on first use;
//!   `cargo xtask bench --train` times the training step against PyTorch + Open3D's;
//!   `cargo xtask bench --dmcf [ARGS]` one step of DMCF's published network against its
//!   port (`lf bench --model ../shared/fixtures/dmcf/dmcf_liquid3d.safetensors`), the
//!   engine's figure alone when the venv cannot be made;
//!   `cargo xtask bench --gns [ARGS]` one GNS step and training sample (LagrangeBench's
//!   defaults, seeded weights, the example's 8,000-particle cube) against LagrangeBench's
//!   jitted JAX step (`lf bench --gns`, peers/gns/.venv made by peers/gns/setup.sh).
//! - `cargo xtask bench-sph [ARGS]`: wall seconds per simulated second of our DFSPH (CPU
//!   and GPU solvers) on the example scene side by side with SPlisHSPlasH 2.19 from the
//!   same venv (`lf bench-sph --peer-python ...`).

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

fn run(cmd: &mut Command) -> Result<(), String> {
    eprintln!("xtask: {cmd:?}");
    let status = cmd
        .status()
        .map_err(|e| format!("cannot start {cmd:?}: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("{cmd:?} failed with {status}"))
    }
}

/// True when some Vulkan ICD is installed (lavapipe or a GPU driver).
fn vulkan_present() -> bool {
    let dirs = [
        "/usr/share/vulkan/icd.d",
        "/etc/vulkan/icd.d",
        "/usr/local/share/vulkan/icd.d",
    ];
    std::env::var_os("VK_ICD_FILENAMES").is_some()
        || std::env::var_os("VK_DRIVER_FILES").is_some()
        || dirs.iter().any(|d| {
            std::fs::read_dir(d)
                .map(|mut r| r.next().is_some())
                .unwrap_or(false)
        })
}

/// Installs the software Vulkan adapter where a machine has no Vulkan driver at all.
fn ensure_adapter() -> Result<(), String> {
    if vulkan_present() {
        return Ok(());
    }
    if !Path::new("/usr/bin/apt-get").exists() {
        return Err("no Vulkan driver found; install one (e.g. Mesa's lavapipe)".into());
    }
    let root_user = Command::new("id")
        .arg("-u")
        .output()
        .map(|o| o.stdout == b"0\n")
        .unwrap_or(false);
    if !root_user {
        return Err(
            "no Vulkan driver found; run as root or `apt-get install mesa-vulkan-drivers`".into(),
        );
    }
    run(Command::new("apt-get").args(["update", "-q"]))?;
    run(Command::new("apt-get")
        .args(["install", "-y", "-q", "mesa-vulkan-drivers"])
        .env("DEBIAN_FRONTEND", "noninteractive"))
}

fn cargo() -> Command {
    let mut c = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    c.current_dir(root());
    // lavapipe's WSI layer complains without it, although compute never presents.
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        c.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    c
}

/// The peers' Python venv (Open3D, torch, SPlisHSPlasH), made once under target/
/// (about 3 GB), or an existing one's python named by `LF_PEERS_PYTHON`.
fn peers_python() -> Result<PathBuf, String> {
    if let Some(p) = std::env::var_os("LF_PEERS_PYTHON") {
        return Ok(PathBuf::from(p));
    }
    let venv = root().join("target/peers-venv");
    let python = venv.join("bin/python");
    if !python.exists() {
        let setup = root().join("../shared/peers/setup.sh");
        run(Command::new("bash").arg(&setup).arg(&venv))?;
    }
    Ok(python)
}

/// LagrangeBench's venv (JAX on the CPU), peers/gns/.venv, made by peers/gns/setup.sh on
/// first use.
fn gns_python() -> Result<PathBuf, String> {
    let python = root().join("peers/gns/.venv/bin/python");
    if !python.exists() {
        run(Command::new("bash").arg(root().join("peers/gns/setup.sh")))?;
    }
    Ok(python)
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (job, rest) = match args.split_first() {
        Some((j, r)) => (j.as_str(), r.to_vec()),
        None => ("help", Vec::new()),
    };
    let result = match job {
        "test" => {
            ensure_adapter().and_then(|_| run(cargo().args(["test", "--workspace"]).args(&rest)))
        }
        "rollout" => ensure_adapter().and_then(|_| {
            run(cargo()
                .args(["run", "--release", "-p", "lf-cli", "--", "rollout"])
                .args(&rest))
        }),
        "bench" if rest.iter().any(|a| a == "--dmcf") => ensure_adapter().and_then(|_| {
            let model = root().join("../shared/fixtures/dmcf/dmcf_liquid3d.safetensors");
            let mut cmd = cargo();
            cmd.args(["run", "--release", "-p", "lf-cli", "--", "bench", "--model"])
                .arg(model);
            match peers_python() {
                Ok(py) => drop(cmd.arg("--peer-python").arg(py)),
                Err(e) => eprintln!("xtask: no peers' venv ({e}): the engine's figure only"),
            }
            run(cmd.args(rest.iter().filter(|a| *a != "--dmcf")))
        }),
        "bench" if rest.iter().any(|a| a == "--gns") => ensure_adapter().and_then(|_| {
            let mut cmd = cargo();
            cmd.args(["run", "--release", "-p", "lf-cli", "--", "bench"]);
            match gns_python() {
                Ok(py) => drop(cmd.arg("--gns-python").arg(py)),
                Err(e) => {
                    eprintln!("xtask: no LagrangeBench venv ({e}): the engine's figures only")
                }
            }
            run(cmd.args(&rest))
        }),
        "bench" => ensure_adapter()
            .and_then(|_| peers_python())
            .and_then(|py| {
                run(cargo()
                    .args([
                        "run",
                        "--release",
                        "-p",
                        "lf-cli",
                        "--",
                        "bench",
                        "--peer-python",
                    ])
                    .arg(py)
                    .args(&rest))
            }),
        "bench-sph" => ensure_adapter()
            .and_then(|_| peers_python())
            .and_then(|py| {
                run(cargo()
                    .args([
                        "run",
                        "--release",
                        "-p",
                        "lf-cli",
                        "--",
                        "bench-sph",
                        "--peer-python",
                    ])
                    .arg(py)
                    .args(&rest))
            }),
        _ => {
            eprintln!("usage: cargo xtask test|rollout|bench|bench-sph [ARGS]");
            return ExitCode::from(2);
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("xtask: {e}");
            ExitCode::FAILURE
        }
    }
}
