//! Writes a small rollout to open in Foxglove: a falling, spreading block of fluid on
//! `/fluid` (with speed) above a floor of boundary points on `/boundary` (with normals).
//!
//! `cargo run -p lf-data --example sample_rollout -- sample.mcap`

use std::collections::BTreeMap;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "sample.mcap".into());
    let settings = BTreeMap::from([
        (
            "generator".to_string(),
            "lf-data sample_rollout".to_string(),
        ),
        ("dt".to_string(), "0.02".to_string()),
    ]);
    let mut w = lf_data::RolloutWriter::create(&path, settings)?;

    let floor: Vec<[f32; 3]> = (0..40 * 40)
        .map(|i| {
            [
                (i % 40) as f32 * 0.05 - 1.0,
                0.0,
                (i / 40) as f32 * 0.05 - 1.0,
            ]
        })
        .collect();
    let (nx, ny, nz) = (
        vec![0.0; floor.len()],
        vec![1.0; floor.len()],
        vec![0.0; floor.len()],
    );
    w.write_frame(
        lf_data::BOUNDARY_TOPIC,
        0.0,
        &floor,
        &[("nx", &nx), ("ny", &ny), ("nz", &nz)],
    )?;

    let block: Vec<[f32; 3]> = (0..10 * 10 * 10)
        .map(|i| [(i % 10) as f32, (i / 10 % 10) as f32, (i / 100) as f32])
        .map(|[a, b, c]| [a * 0.05 - 0.25, b * 0.05 + 1.0, c * 0.05 - 0.25])
        .collect();
    for k in 0..50 {
        let t = k as f64 / 50.0;
        let fall = (4.9 * t * t) as f32;
        let positions: Vec<[f32; 3]> = block
            .iter()
            .map(|&[x, y, z]| {
                [
                    x * (1.0 + t as f32),
                    (y - fall).max(0.0),
                    z * (1.0 + t as f32),
                ]
            })
            .collect();
        let speed = vec![(9.8 * t) as f32; positions.len()];
        w.write_frame(lf_data::FLUID_TOPIC, t, &positions, &[("speed", &speed)])?;
    }
    w.finish()?;
    println!("wrote {path}");
    Ok(())
}
