// Shared by every sph_*.wgsl stage (`//!include sph_common`): the
// solver constants, SPlisHSPlasH's cubic spline (crates/sph/src/kernel.rs, same float
// order) and the time-step record.
//!include index

struct Params {
    n: u32,              // fluid particles (query rows)
    n_boundary: u32,
    mode: u32,           // stage variant, see each stage
    len: u32,            // reductions: entries of src
    volume: f32,         // fluid particle volume V = 0.8 (2r)^3
    density0: f32,       // rho0
    radius: f32,         // kernel support h = 4r
    kernel_k: f32,       // 8 / (pi h^3)
    kernel_l: f32,       // 48 / (pi h^3)
    w_zero: f32,         // W(0)
    xsph_fluid: f32,
    xsph_boundary: f32,
    gravity: vec3<f32>,
    particle_radius: f32,
    cfl_factor: f32,
    cfl_min: f32,
    cfl_max: f32,
    dst_offset: u32,     // reductions: where the last level writes in dst
    viscosity: f32,      // standard viscosity nu, nu_b
    viscosity_boundary: f32,
    surface_tension: f32,          // Becker & Teschner k, k_b
    surface_tension_boundary: f32,
}

@group(0) @binding(0) var<uniform> P: Params;

// SPlisHSPlasH's m_eps (TimeStepDFSPH).
const EPS: f32 = 1.0e-5;
// Fewer fluid + boundary neighbours: "particle deficiency" of the divergence solve.
const MIN_NEIGHBORS_DIVERGENCE: u32 = 20u;

// The time-step record `state` (f32): h, 1/h, h^2, 1/h^2 (written together by the host
// or by the CFL stage, so every stage sees the same rounding) and the error sum.
const STATE_H: u32 = 0u;
const STATE_INV_H: u32 = 1u;
const STATE_H2: u32 = 2u;
const STATE_INV_H2: u32 = 3u;
const STATE_ERROR_SUM: u32 = 4u;

// W at distance r (CubicKernel::w_scalar).
fn kernel_w_scalar(r: f32) -> f32 {
    let q = r / P.radius;
    if (q <= 1.0) {
        if (q <= 0.5) {
            let q2 = q * q;
            let q3 = q2 * q;
            return P.kernel_k * (6.0 * q3 - 6.0 * q2 + 1.0);
        }
        let f = 1.0 - q;
        return P.kernel_k * (2.0 * (f * f * f));
    }
    return 0.0;
}

fn kernel_w(x: vec3<f32>) -> f32 {
    return kernel_w_scalar(length(x));
}

// grad W(x), x = x_i - x_j (CubicKernel::grad_w).
fn kernel_grad_w(x: vec3<f32>) -> vec3<f32> {
    let rl = length(x);
    let q = rl / P.radius;
    if (rl > 1.0e-9 && q <= 1.0) {
        let gradq = (x / rl) / P.radius;
        if (q <= 0.5) {
            return (P.kernel_l * q * (3.0 * q - 2.0)) * gradq;
        }
        let f = 1.0 - q;
        return (P.kernel_l * (-f * f)) * gradq;
    }
    return vec3<f32>(0.0);
}
