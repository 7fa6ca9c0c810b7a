//! Where a training sample's time goes on the current adapter. Ignored by default:
//! `LF_TIMING_DATA=DIR/train cargo test --release -p lf-train --test timing -- --ignored --nocapture`
mod common;

use std::time::Instant;

use lf_train::dataset::load_split;
use lf_train::{SceneBoundary, TrainGraph, init_weights};

#[test]
#[ignore]
fn sample_timing() {
    let Some(dir) = std::env::var_os("LF_TIMING_DATA") else {
        eprintln!("set LF_TIMING_DATA to a split directory");
        return;
    };
    let gpu = common::gpu();
    let scenes = load_split(std::path::Path::new(&dir)).unwrap();
    let cfg = lf_sim::NetworkConfig {
        layer_channels: vec![16, 32, 32, 3],
        ..Default::default()
    };
    let w = init_weights(&cfg, 1);
    let mut graph = TrainGraph::new(&gpu, &w);
    for round in 0..2 {
        for sc in scenes.iter().take(4) {
            let s = sc.sample(10, 2);
            let t = Instant::now();
            let b = SceneBoundary::new(&gpu, &cfg, &s.box_positions, &s.box_normals).unwrap();
            let tb = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            graph.accumulate(&b, &s, 1.0, true).unwrap();
            let t1 = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            graph.accumulate(&b, &s, 1.0, true).unwrap();
            let t2 = t.elapsed().as_secs_f64() * 1e3;
            eprintln!(
                "round {round}: {} fluid, {} boundary: boundary {tb:.0} ms, sample {t1:.0} ms (new size), again {t2:.0} ms",
                s.n_fluid(),
                s.box_positions.len()
            );
        }
    }
}
