//! The engine inside another wgpu app: the app opens its own device, hands it to the
//! engine, steps a learned simulator on a scene and keeps the positions on that device.
//!
//!     cargo run --release --example embed [-- MODEL.safetensors]
//!
//! Without an argument it runs a model this project trained (`assets/models/`).

use std::path::{Path, PathBuf};

use lfluids::gpu::{Gpu, wgpu};
use lfluids::scene::Scene;
use lfluids::sim::{ParticleSet, load_network};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let model = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("assets/models/cconv_small.safetensors"));

    // The app's own device, as any wgpu app has one.
    let (device, queue, info) = pollster::block_on(async {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
        let adapter = instance.request_adapter(&Default::default()).await?;
        let (device, queue) = adapter.request_device(&Default::default()).await?;
        Ok::<_, Box<dyn std::error::Error>>((device, queue, adapter.get_info()))
    })?;
    let gpu = Gpu::from_device(device, queue, info);

    // A scene (the paper's box with a 0.5 m cube of fluid) and the network its file names.
    let scene = Scene::load(root.join("assets/scenes/example_small.json"))?;
    let net = load_network(&model)?;
    let (boundary, fluid) = (scene.boundary(), scene.initial_fluid());
    let set = ParticleSet {
        boundary_positions: &boundary.positions,
        boundary_normals: &boundary.normals,
        positions: &fluid.positions,
        velocities: &fluid.velocities,
    };
    let mut sim = net.simulator(&gpu, set)?;
    for _ in 0..10 {
        sim.step()?;
    }

    // The positions stay on the app's device (bind them to its render pass); reading them
    // back is one call.
    let on_device = sim.positions_buffer();
    let x = sim.positions();
    let lowest = x.iter().map(|p| p[1]).fold(f32::INFINITY, f32::min);
    println!(
        "{} ({}) on {}: {} particles after 10 steps of {} s; positions buffer {} bytes on the \
         device; lowest particle at y = {lowest:.3} m",
        model.display(),
        net.architecture(),
        gpu.describe(),
        sim.n_fluid(),
        net.dt(),
        on_device.bytes(),
    );
    Ok(())
}
