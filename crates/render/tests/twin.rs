//! The renderer on the adapter against its CPU twin (`lf_render::cpu`), pixel for pixel.
//!
//! Tolerance: at least 99.9 % of the pixels of a pass agree within 1/255 on every channel,
//! and every pixel that differs by more lies on a sprite edge (a pixel whose 3×3
//! neighbourhood in the twin's id map holds another sprite or the background). Why: both
//! sides run the same f32 operations on the same uniform block, but the adapter may fuse
//! a multiply and an add, or round a division or square root differently in the last bit
//! (WGSL allows 2.5 ULP for `/`; lavapipe compiles through LLVM). That moves a sprite's
//! centre or radius by about 1e-6 of a pixel: a shade changes by far less than one 8-bit
//! step, so a pixel's colour can only round to the neighbouring step (≤ 1/255), and a
//! pixel changes owner (or coverage) only where its centre lies within that distance of
//! a disc's rim or where two spheres' depths cross: an edge, a tiny share of the pixels.
//! Nothing else may differ, and the share of differing pixels is bounded well above what
//! a rounding difference gives but far below what any real divergence of the two
//! (a shifted sprite, a wrong depth rule, a wrong colour) produces.

use glam::Vec3;
use lf_render::{Boundary, Camera, DEFAULT_FOV_DEG, Image, Positions, Renderer, Settings, Style};
use lf_test_support::{Rng, shared_gpu};

/// Pass size: 160×100, so a row (640 bytes) is not a multiple of the 256-byte copy
/// alignment and the readback's unpadding is exercised.
const W: u32 = 160;
const H: u32 = 100;

struct Scene {
    boundary: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    fluid: Vec<[f32; 3]>,
    speeds: Vec<f32>,
}

/// An open-topped 1×1×1 m box of wall points (normals inwards) and 800 random particles
/// inside it, speeds 0..5 m/s (above the colormap's top, 4 m/s, too).
fn scene() -> Scene {
    let (mut boundary, mut normals) = (Vec::new(), Vec::new());
    let steps = 20;
    for a in 0..=steps {
        for b in 0..=steps {
            let (u, v) = (a as f32 / steps as f32, b as f32 / steps as f32);
            let faces: [([f32; 3], [f32; 3]); 5] = [
                ([u - 0.5, 0.0, v - 0.5], [0.0, 1.0, 0.0]),
                ([-0.5, u, v - 0.5], [1.0, 0.0, 0.0]),
                ([0.5, u, v - 0.5], [-1.0, 0.0, 0.0]),
                ([u - 0.5, v, -0.5], [0.0, 0.0, 1.0]),
                ([u - 0.5, v, 0.5], [0.0, 0.0, -1.0]),
            ];
            for (p, n) in faces {
                boundary.push(p);
                normals.push(n);
            }
        }
    }
    let mut rng = Rng::new(28);
    let fluid: Vec<[f32; 3]> = (0..800)
        .map(|_| {
            [
                rng.uniform(-0.4, 0.4),
                rng.uniform(0.05, 0.6),
                rng.uniform(-0.4, 0.4),
            ]
        })
        .collect();
    let speeds = rng.vec(fluid.len(), 0.0, 5.0);
    Scene {
        boundary,
        normals,
        fluid,
        speeds,
    }
}

fn settings() -> Settings {
    Settings {
        width: W,
        height: H,
        supersample: 1,
        style: Style::for_radius(0.03),
    }
}

fn framing(s: &Scene) -> Camera {
    let (lo, hi) = lf_render::bounds(&s.boundary).unwrap();
    Camera::framing(lo, hi, W as f32 / H as f32, DEFAULT_FOV_DEG)
}

fn boundary(s: &Scene) -> Boundary<'_> {
    Boundary {
        positions: &s.boundary,
        normals: Some(&s.normals),
    }
}

/// Checks a pass from the adapter against the twin's by the tolerance above: the counts
/// in words, or what breaks it.
fn check(gpu: &Image, cpu: &lf_render::cpu::Raster) -> Result<String, String> {
    assert_eq!((gpu.width, gpu.height), (cpu.image.width, cpu.image.height));
    let (w, h) = (gpu.width as i64, gpu.height as i64);
    let (mut exact, mut within, mut beyond) = (0, 0, Vec::new());
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (
                gpu.pixel(x as u32, y as u32),
                cpu.image.pixel(x as u32, y as u32),
            );
            match (0..4).map(|c| a[c].abs_diff(b[c])).max().unwrap() {
                0 => exact += 1,
                1 => within += 1,
                _ => beyond.push((x, y, a, b)),
            }
        }
    }
    let id = |x: i64, y: i64| cpu.ids[(y.clamp(0, h - 1) * w + x.clamp(0, w - 1)) as usize];
    for &(x, y, a, b) in &beyond {
        let edge = (-1..=1).any(|dy| (-1..=1).any(|dx| id(x + dx, y + dy) != id(x, y)));
        if !edge {
            return Err(format!(
                "pixel ({x}, {y}) differs inside a sprite (id {}): adapter {a:?}, twin {b:?}",
                id(x, y)
            ));
        }
    }
    let n = (w * h) as usize;
    if beyond.len() * 1000 > n {
        return Err(format!(
            "{} of {n} pixels differ by more than 1/255 (at most 0.1 % may, on edges)",
            beyond.len()
        ));
    }
    Ok(format!(
        "{n} pixels: {exact} identical, {within} within 1/255, {} beyond (all on sprite edges)",
        beyond.len()
    ))
}

fn compare(gpu: &Image, cpu: &lf_render::cpu::Raster) {
    eprintln!("{}", check(gpu, cpu).unwrap_or_else(|e| panic!("{e}")));
}

/// What share of the pass each kind of sprite covers in the twin: (boundary, fluid).
fn coverage(cpu: &lf_render::cpu::Raster, n_boundary: usize) -> (f64, f64) {
    let n = cpu.ids.len() as f64;
    let b = cpu
        .ids
        .iter()
        .filter(|&&i| i >= 1 && i as usize <= n_boundary)
        .count();
    let f = cpu.ids.iter().filter(|&&i| i as usize > n_boundary).count();
    (b as f64 / n, f as f64 / n)
}

#[test]
fn adapter_matches_cpu_twin() {
    let gpu = shared_gpu();
    let s = scene();
    let cams = [
        framing(&s),
        // From the other side, low, closer, wider: other walls culled, sprites larger.
        Camera::look_at(Vec3::new(-1.2, 0.7, -1.6), Vec3::new(0.0, 0.3, 0.0), 55.0),
    ];
    let mut r = Renderer::new(gpu, settings()).unwrap();
    r.set_boundary(boundary(&s)).unwrap();
    for cam in &cams {
        let on_gpu = r
            .render_pass(cam, Positions::Host(&s.fluid), Some(&s.speeds))
            .unwrap();
        let twin =
            lf_render::cpu::rasterise(&settings(), cam, boundary(&s), &s.fluid, Some(&s.speeds))
                .unwrap();
        let (b, f) = coverage(&twin, s.boundary.len());
        eprintln!(
            "boundary covers {:.1} %, fluid {:.1} %",
            100.0 * b,
            100.0 * f
        );
        // The comparison means something: both kinds of sprite are on screen.
        assert!(b > 0.02 && f > 0.05, "boundary {b}, fluid {f}");
        compare(&on_gpu, &twin);
        if let Some(dir) = std::env::var_os("LF_RENDER_DUMP") {
            let dir = std::path::PathBuf::from(dir);
            let k = cams.iter().position(|c| c == cam).unwrap();
            lf_render::write_png(dir.join(format!("gpu{k}.png")), &on_gpu).unwrap();
            lf_render::write_png(dir.join(format!("cpu{k}.png")), &twin.image).unwrap();
        }
    }
}

/// Same inputs, same bytes; the simulator's buffer (`vec4<f32>` rows) renders as the host
/// slice does; moved particles give another image, which the twin also matches.
#[test]
fn deterministic_and_sensitive() {
    let gpu = shared_gpu();
    let s = scene();
    let cam = framing(&s);
    let mut r = Renderer::new(gpu, settings()).unwrap();
    r.set_boundary(boundary(&s)).unwrap();
    let first = r
        .render(&cam, Positions::Host(&s.fluid), Some(&s.speeds))
        .unwrap();
    let again = r
        .render(&cam, Positions::Host(&s.fluid), Some(&s.speeds))
        .unwrap();
    assert_eq!(first, again, "same inputs, same bytes");
    let rows: Vec<[f32; 4]> = s.fluid.iter().map(|p| [p[0], p[1], p[2], 7.0]).collect();
    let buffer = gpu.upload("positions", &rows);
    let device = r
        .render(&cam, Positions::Device(&buffer), Some(&s.speeds))
        .unwrap();
    assert_eq!(first, device, "a device buffer renders as the host slice");

    let moved: Vec<[f32; 3]> = s.fluid.iter().map(|p| [p[0] + 0.05, p[1], p[2]]).collect();
    let shifted = r
        .render(&cam, Positions::Host(&moved), Some(&s.speeds))
        .unwrap();
    let changed = (first.rgba.chunks(4).zip(shifted.rgba.chunks(4)))
        .filter(|(a, b)| a != b)
        .count();
    assert!(
        changed * 20 > (W * H) as usize,
        "moving the fluid 5 cm changed only {changed} pixels"
    );
    let twin = lf_render::cpu::rasterise(&settings(), &cam, boundary(&s), &moved, Some(&s.speeds))
        .unwrap();
    compare(&shifted, &twin);
    // The check can fail: the unmoved frame is not the moved fluid's twin.
    let first_pass = r
        .render_pass(&cam, Positions::Host(&s.fluid), Some(&s.speeds))
        .unwrap();
    let err = check(&first_pass, &twin).unwrap_err();
    eprintln!("unmoved against moved: {err}");

    // Other speeds, same positions: other colours.
    let slow = r.render(&cam, Positions::Host(&s.fluid), None).unwrap();
    assert_ne!(first, slow);
}

/// The output size is the pass's downsampled, and the twin's `render` agrees with the
/// adapter's after it where their passes do.
#[test]
fn supersampled_frame_is_the_pass_downsampled() {
    let gpu = shared_gpu();
    let s = scene();
    let settings = Settings {
        width: W / 2,
        height: H / 2,
        supersample: 2,
        ..settings()
    };
    let cam = framing(&s);
    let mut r = Renderer::new(gpu, settings).unwrap();
    r.set_boundary(boundary(&s)).unwrap();
    let pass = r
        .render_pass(&cam, Positions::Host(&s.fluid), Some(&s.speeds))
        .unwrap();
    let frame = r
        .render(&cam, Positions::Host(&s.fluid), Some(&s.speeds))
        .unwrap();
    assert_eq!((frame.width, frame.height), (W / 2, H / 2));
    assert_eq!(frame, pass.downsample(2));
    let twin = lf_render::cpu::rasterise(&settings, &cam, boundary(&s), &s.fluid, Some(&s.speeds))
        .unwrap();
    compare(&pass, &twin);
}

#[test]
fn bad_inputs_are_refused_by_name() {
    let gpu = shared_gpu();
    let zero = Settings {
        width: 0,
        ..settings()
    };
    let err = Renderer::new(gpu, zero).err().unwrap().to_string();
    assert_eq!(err, "width: expected at least 1, got 0");
    let s = scene();
    let mut r = Renderer::new(gpu, settings()).unwrap();
    let err = r
        .render(
            &framing(&s),
            Positions::Host(&s.fluid),
            Some(&s.speeds[1..]),
        )
        .err()
        .unwrap()
        .to_string();
    assert_eq!(err, "speeds: 799 values for 800 particles");
    let bad = Boundary {
        positions: &s.boundary,
        normals: Some(&s.normals[1..]),
    };
    assert!(
        r.set_boundary(bad)
            .unwrap_err()
            .to_string()
            .starts_with("boundary normals")
    );
    let cam = Camera::look_at(Vec3::ONE, Vec3::ONE, 40.0);
    let err = r
        .render(&cam, Positions::Host(&s.fluid), None)
        .err()
        .unwrap();
    assert!(err.to_string().starts_with("camera eye"), "{err}");
}
