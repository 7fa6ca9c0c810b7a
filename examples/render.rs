//! Compute and rendering on one device: the app opens its device, steps a learned
//! simulator on it, and draws the simulator's own positions buffer with `lfluids::render`
//! on the same device (no copy to the host for the positions), writing one PNG.
//!
//!     cargo run --release --example render [-- OUT.png]
//!
//! Without an argument it writes `out/render_example.png`.

use std::path::{Path, PathBuf};

use lfluids::gpu::{Gpu, wgpu};
use lfluids::render::{Boundary, Camera, DEFAULT_FOV_DEG, Positions, Renderer, Settings, Style};
use lfluids::scene::Scene;
use lfluids::sim::{ParticleSet, load_network};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("out/render_example.png"));

    // The app's own device, as any wgpu app has one.
    let (device, queue, info) = pollster::block_on(async {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
        let adapter = instance.request_adapter(&Default::default()).await?;
        let (device, queue) = adapter.request_device(&Default::default()).await?;
        Ok::<_, Box<dyn std::error::Error>>((device, queue, adapter.get_info()))
    })?;
    let gpu = Gpu::from_device(device, queue, info);

    // The paper's box with a 0.5 m cube of fluid, and the model this project trained.
    let scene = Scene::load(root.join("assets/scenes/example_small.json"))?;
    let net = load_network(&root.join("assets/models/cconv_small.safetensors"))?;
    let (boundary, fluid) = (scene.boundary(), scene.initial_fluid());
    let mut sim = net.simulator(
        &gpu,
        ParticleSet {
            boundary_positions: &boundary.positions,
            boundary_normals: &boundary.normals,
            positions: &fluid.positions,
            velocities: &fluid.velocities,
        },
    )?;
    for _ in 0..25 {
        sim.step()?;
    }

    // A renderer on the same device: the boundary uploaded once, the default camera
    // framing the container, spheres of the model's particle radius.
    let settings = Settings {
        style: Style::for_radius(net.particle_radius()),
        ..Settings::default()
    };
    let mut renderer = Renderer::new(&gpu, settings)?;
    renderer.set_boundary(Boundary {
        positions: &boundary.positions,
        normals: Some(&boundary.normals),
    })?;
    let (lo, hi) = lfluids::render::bounds(&boundary.positions).ok_or("the scene has no walls")?;
    let aspect = settings.width as f32 / settings.height as f32;
    let camera = Camera::framing(lo, hi, aspect, DEFAULT_FOV_DEG);
    // The simulator's positions buffer binds as it is; speeds colour the spheres.
    let speeds: Vec<f32> = (sim.velocities().iter())
        .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
        .collect();
    let image = renderer.render(
        &camera,
        Positions::Device(sim.positions_buffer()),
        Some(&speeds),
    )?;
    if let Some(dir) = out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    lfluids::render::write_png(&out, &image)?;
    println!(
        "{} particles after 25 steps on {}: {}×{} frame written to {}",
        sim.n_fluid(),
        gpu.describe(),
        image.width,
        image.height,
        out.display()
    );
    Ok(())
}
