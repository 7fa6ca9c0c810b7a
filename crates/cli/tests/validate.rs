//! `lf validate`: the dam break against Martin & Moyce (1952) (fast: 1,000 particles,
//! 338 steps, a few seconds), and the example scene against SPlisHSPlasH (`#[ignore]`d:
//! about 3 minutes for the peer and 1–2 for us; needs the peers' venv in
//! `LF_PEERS_PYTHON`).

use std::process::Command;

fn lf() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_lf"));
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        c.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    c
}

/// The number after `key` in `text` (up to a `%`).
fn figure(text: &str, key: &str) -> f64 {
    let rest = &text[text
        .find(key)
        .unwrap_or_else(|| panic!("no {key:?} in\n{text}"))
        + key.len()..];
    let num: String = rest
        .trim_start()
        .chars()
        .take_while(|c| c.is_ascii_digit() || *c == '.' || *c == '-')
        .collect();
    num.parse()
        .unwrap_or_else(|_| panic!("no number after {key:?} in\n{text}"))
}

#[test]
fn dam_break_front_follows_martin_and_moyce() {
    let o = lf()
        .args(["validate", "dam-break", "--max-mean-error", "0.10"])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    eprintln!("{out}{}", String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "lf validate dam-break failed");
    // 15 rows of the table, and the summary.
    assert_eq!(out.lines().filter(|l| l.contains('%')).count(), 16, "{out}");
    let mean = figure(&out, "mean |ΔZ|/Z: Z_max");
    assert!(mean > 0.0 && mean <= 10.0, "mean front error {mean}%");
}

#[test]
fn example_refuses_a_bad_volume_factor_before_the_peer_runs() {
    for bad in ["0", "-0.8", "nan"] {
        let o = lf()
            .args(["validate", "example", &format!("--volume-factor={bad}")])
            .args(["--peer-python", "/nonexistent/python"])
            .output()
            .unwrap();
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("--volume-factor must be"), "{bad}: {err}");
    }
}

#[test]
fn dam_break_refuses_bad_sizes_naming_the_flag() {
    let o = lf()
        .args(["validate", "dam-break", "--a", "0"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--a"), "{err}");
}

#[test]
#[ignore = "runs SPlisHSPlasH (about 3 minutes) and 2,000 DFSPH steps; needs LF_PEERS_PYTHON"]
fn example_scene_against_splishsplash() {
    lf_test_support::require_shared!("peers/sph_reference.py");
    let Some(py) = std::env::var_os("LF_PEERS_PYTHON") else {
        panic!("set LF_PEERS_PYTHON to the peers' venv python (../shared/peers/setup.sh)");
    };
    // SPlisHSPlasH 2.19's particle volume (2r)³ and our closest viscosity
    // (docs/ground-truth.md); measured: 0.014 m, 2.6 %, 5.7 %, 0.030 m.
    let o = lf()
        .args([
            "validate",
            "example",
            "--every",
            "10",
            "--volume-factor",
            "1.0",
            "--peer-python",
        ])
        .arg(py)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    eprintln!("{out}{}", String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "lf validate example failed");
    let com = figure(&out, "max |Δcom|");
    let ke = figure(&out, "max |ΔKE|");
    let rho = figure(&out, "max |Δρ̄|");
    let nearest = figure(&out, "mean nearest-particle distance");
    assert!(com < 0.03, "centre of mass apart by {com} m");
    assert!(ke < 5.0, "kinetic energy apart by {ke}% of its peak");
    assert!(rho < 8.0, "mean density apart by {rho}% of ρ0");
    assert!(nearest < 0.05, "mean nearest-particle distance {nearest} m");
}
