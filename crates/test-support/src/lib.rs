//! What the workspace's tests share (a dev-dependency only): the adapter, set up one way
//! and named in the log, one seeded generator for random inputs, and the reference
//! fixtures beside the checkout (`../shared`), whose tests skip, saying so, where it is missing.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use lf_gpu::{AdapterChoice, Gpu};

/// A fresh device on the default adapter, printed so that a log says what ran the test.
pub fn gpu() -> Gpu {
    let gpu = Gpu::new(&AdapterChoice::resolve(None))
        .expect("a wgpu adapter (install mesa-vulkan-drivers)");
    eprintln!("adapter: {}", gpu.describe());
    gpu
}

/// One device for all the tests of a binary (device creation dominates small tests).
pub fn shared_gpu() -> &'static Gpu {
    static GPU: OnceLock<Gpu> = OnceLock::new();
    GPU.get_or_init(gpu)
}

/// xorshift64* (Vigna 2016): reproducible inputs without a dependency. Tests' expected
/// values depend on these exact sequences.
pub struct Rng(pub u64);

impl Rng {
    /// The state from a small seed, spread by the golden ratio (never zero).
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    pub fn next_u32(&mut self) -> u32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 32) as u32
    }

    /// Uniform in [0, 1) on 24 bits (exact in f32).
    pub fn unit(&mut self) -> f32 {
        (self.next_u32() >> 8) as f32 / (1u32 << 24) as f32
    }

    /// Uniform in [−1, 1).
    pub fn sym(&mut self) -> f32 {
        2.0 * self.unit() - 1.0
    }

    /// `lo + (hi − lo)·u`, `u` from all 32 bits.
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * (self.next_u32() as f32 / 4294967296.0)
    }

    pub fn vec(&mut self, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n).map(|_| self.uniform(lo, hi)).collect()
    }

    pub fn points(&mut self, n: usize, lo: f32, hi: f32) -> Vec<[f32; 3]> {
        (0..n)
            .map(|_| [0; 3].map(|_| self.uniform(lo, hi)))
            .collect()
    }
}

/// `../shared` beside the checkout (the reference fixtures and peers, under their own
/// licences), or `$LF_SHARED` when set: the folder itself, whether or not it exists.
pub fn shared_dir() -> PathBuf {
    match std::env::var_os("LF_SHARED") {
        Some(dir) => PathBuf::from(dir),
        // This crate is `crates/test-support`: the workspace root is two folders up.
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared"),
    }
}

/// `<shared>/<rel>` (see [`shared_dir`]) without checking it exists: for helpers called by
/// a test that has already passed [`require_shared!`].
pub fn shared_path(rel: &str) -> PathBuf {
    shared_dir().join(rel)
}

/// True where a missing fixture must fail rather than skip: `CI` or `LF_REQUIRE_SHARED`
/// set (and neither empty, `0` nor `false`), as on CI, which always has `../shared`.
pub fn shared_required() -> bool {
    ["CI", "LF_REQUIRE_SHARED"].iter().any(|k| {
        std::env::var(k)
            .is_ok_and(|v| !matches!(v.trim().to_ascii_lowercase().as_str(), "" | "0" | "false"))
    })
}

/// `<shared>/<rel>` when it exists; otherwise prints one line to stderr,
/// `skipped: <package>/<binary>::<test>: ../shared/<rel> is missing (...)` (past the
/// harness's capture, so it shows in a passing run), and returns `None` for the test to
/// return early, or panics with that message under [`shared_required`].
#[track_caller]
pub fn shared(rel: &str) -> Option<PathBuf> {
    let path = shared_path(rel);
    if path.exists() {
        return Some(path);
    }
    let mut msg = format!(
        "{}: ../shared/{rel} is missing (the reference fixtures beside the checkout)",
        test_name(std::panic::Location::caller())
    );
    if let Some(dir) = std::env::var_os("LF_SHARED") {
        msg += &format!("; LF_SHARED={}", Path::new(&dir).display());
    }
    if shared_required() {
        panic!("{msg}; CI or LF_REQUIRE_SHARED is set, so this is an error, not a skip");
    }
    // One write of the whole line, so that tests skipped at once do not interleave.
    let _ = std::io::stderr().write_all(format!("skipped: {msg}\n").as_bytes());
    None
}

/// `<package>/<binary>::<test>`: the package cargo runs the test for, the test binary
/// (`loss` of `loss-1eaac386…`) and the harness's thread name, which is the test's; the
/// caller's place where the thread has no name.
fn test_name(at: &std::panic::Location<'_>) -> String {
    let package = std::env::var("CARGO_PKG_NAME").map_or(String::new(), |p| p + "/");
    let exe = std::env::current_exe().ok();
    let stem = exe
        .as_deref()
        .and_then(Path::file_stem)
        .and_then(|s| s.to_str());
    // Cargo names test binaries `<target>-<16 hex digits>`.
    let binary = stem.map(|s| match s.rsplit_once('-') {
        Some((t, h)) if h.len() == 16 && h.bytes().all(|b| b.is_ascii_hexdigit()) => t,
        _ => s,
    });
    let thread = std::thread::current();
    match (binary, thread.name().filter(|&n| n != "main")) {
        (Some(b), Some(t)) => format!("{package}{b}::{t}"),
        (None, Some(t)) => format!("{package}{t}"),
        (_, None) => format!("{}:{}", at.file(), at.line()),
    }
}

/// The path of a fixture under `../shared` (see [`shared`]), or returns from the calling
/// test (`()`), printing one `skipped:` line, when it is missing; panics instead when
/// `CI` or `LF_REQUIRE_SHARED` is set. Put it at the top of the test:
///
/// ```text
/// let weights = lf_test_support::require_shared!("fixtures/dlf/dlf_pretrained.safetensors");
/// ```
#[macro_export]
macro_rules! require_shared {
    ($rel:expr) => {
        match $crate::shared($rel) {
            Some(path) => path,
            None => return,
        }
    };
}

/// A small scene for the networks' gradient checks: a 4³ fluid block at 5 cm spacing just
/// above a 1 × 1 m floor patch of points 5 cm apart (normals up, into the fluid), with
/// velocities drawn from `rng` (±0.5 m/s, falling at 1 m/s on average). Returns
/// `[positions, velocities, floor, floor normals]`.
pub fn block_over_floor(rng: &mut Rng) -> [Vec<[f32; 3]>; 4] {
    let x: Vec<[f32; 3]> = (0..64)
        .map(|i| {
            let (a, b, c) = ((i % 4) as f32, ((i / 4) % 4) as f32, (i / 16) as f32);
            [0.05 * a - 0.075, 0.06 + 0.05 * b, 0.05 * c - 0.075]
        })
        .collect();
    let v: Vec<[f32; 3]> = (0..64)
        .map(|_| [rng.sym() * 0.5, rng.sym() * 0.5 - 1.0, rng.sym() * 0.5])
        .collect();
    let floor: Vec<[f32; 3]> = (0..21 * 21)
        .map(|i| {
            [
                0.05 * (i % 21) as f32 - 0.5,
                0.0,
                0.05 * (i / 21) as f32 - 0.5,
            ]
        })
        .collect();
    let normals = vec![[0.0, 1.0, 0.0]; floor.len()];
    [x, v, floor, normals]
}
