//! GNS against LagrangeBench 0.2.0 (peers/gns/gns_reference.py, fixtures in
//! peers/fixtures/gns): the real architecture (latent 128, 10 blocks) with seeded weights
//! on 300 particles. The CPU twin's features, normalised acceleration and next positions
//! against the peer's float64 run, its gradients of `Σ acc·w` against JAX's, the GPU
//! forward against both, and the loader's errors.

use std::path::{Path, PathBuf};

use lfluids::grid::Csr;
use lfluids::sim::gns::cpu::{Graph, backward_cpu, features_cpu, forward_cpu, integrate};
use lfluids::sim::gns::gpu::GpuSimulator;
use lfluids::sim::gns::{GNS, Gns, GnsConfig, GnsState};
use lfluids::sim::{Architectures, CONFIG_KEY, Simulate, WeightsError};
use safetensors::SafeTensors;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("peers/fixtures/gns")
        .join(name)
}

struct Fixture {
    bytes: Vec<u8>,
    path: PathBuf,
}

impl Fixture {
    fn load(name: &str) -> Self {
        let path = fixture(name);
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        Self { bytes, path }
    }

    fn st(&self) -> SafeTensors<'_> {
        SafeTensors::deserialize(&self.bytes).expect("safetensors")
    }

    fn f32s(&self, name: &str) -> (Vec<f32>, Vec<usize>) {
        let st = self.st();
        let t = st
            .tensor(name)
            .unwrap_or_else(|_| panic!("{}: no `{name}`", self.path.display()));
        assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name}");
        (bytemuck::pod_collect_to_vec(t.data()), t.shape().to_vec())
    }

    fn i32s(&self, name: &str) -> Vec<u32> {
        let st = self.st();
        let t = st.tensor(name).expect(name);
        assert_eq!(t.dtype(), safetensors::Dtype::I32, "{name}");
        let v: Vec<i32> = bytemuck::pod_collect_to_vec(t.data());
        v.into_iter().map(|x| x as u32).collect()
    }

    /// The file's one metadata entry: the network's config, with what the peer says of
    /// the fixture under `fixture`.
    fn config(&self) -> serde_json::Value {
        let (_, m) = SafeTensors::read_metadata(&self.bytes).expect("metadata");
        let json = m
            .metadata()
            .as_ref()
            .and_then(|m| m.get(CONFIG_KEY))
            .expect(CONFIG_KEY);
        serde_json::from_str(json).expect("JSON")
    }

    fn about(&self, key: &str) -> serde_json::Value {
        self.config()["fixture"][key].clone()
    }
}

/// The fixture's scene: `[6][n]` frames, the types, the peer's edges as CSR.
struct Scene {
    gns: Gns,
    frames: Vec<Vec<[f32; 3]>>,
    types: Vec<u32>,
    graph: Graph,
}

fn scene(fx: &Fixture) -> Scene {
    let config = fx.config();
    let seed = config["seed"].as_u64().expect("seed");
    let gns = Gns::seeded(GnsConfig::from_json(&config).expect("config"), seed);
    let (pos, shape) = fx.f32s("position_history");
    let (n, t) = (shape[0], shape[1]);
    assert_eq!(t, gns.config.history + 1);
    let frames = (0..t)
        .map(|k| {
            (0..n)
                .map(|i| std::array::from_fn(|c| pos[(i * t + k) * 3 + c]))
                .collect()
        })
        .collect();
    let types = fx.i32s("particle_type");
    let (recv, send) = (fx.i32s("receivers"), fx.i32s("senders"));
    let mut row_splits = vec![0u32; n + 1];
    for &r in &recv {
        row_splits[r as usize + 1] += 1;
    }
    for i in 0..n {
        row_splits[i + 1] += row_splits[i];
    }
    assert!(
        recv.windows(2).all(|w| w[0] <= w[1]),
        "edges sorted by receiver"
    );
    let graph = Graph::new(Csr {
        row_splits,
        index: send,
    });
    Scene {
        gns,
        frames,
        types,
        graph,
    }
}

/// max |a − b| / max |b|.
fn relative(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0f32, |m, x| m.max(x.abs()));
    a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale
}

/// ‖a − b‖ / ‖b‖ in f64.
fn relative_l2(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let d: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum();
    let n: f64 = b.iter().map(|y| f64::from(*y).powi(2)).sum();
    (d / n).sqrt()
}

#[test]
fn neighbour_lists_are_lagrangebenchs() {
    let fx = Fixture::load("gns_forward.safetensors");
    let s = scene(&fx);
    let ours = Graph::radius(&s.frames[s.frames.len() - 1], s.gns.config.radius);
    assert_eq!(
        ours.csr, s.graph.csr,
        "the grid's lists are jax_md's (self included)"
    );
}

#[test]
fn cpu_twin_matches_lagrangebench_forward() {
    let fx = Fixture::load("gns_forward.safetensors");
    let s = scene(&fx);
    let f = features_cpu(&s.gns, &s.frames, &s.types, &s.graph);
    let width = s.gns.config.node_inputs();
    let h = s.gns.config.history;
    let n = s.types.len();
    let (vel, _) = fx.f32s("vel_hist");
    let (bound, _) = fx.f32s("bound");
    let ours_vel: Vec<f32> = (0..n)
        .flat_map(|i| f.node[i * width..i * width + 3 * h].to_vec())
        .collect();
    let ours_bound: Vec<f32> = (0..n)
        .flat_map(|i| f.node[i * width + 3 * h..i * width + 3 * h + 6].to_vec())
        .collect();
    let (disp, _) = fx.f32s("rel_disp");
    let (dist, _) = fx.f32s("rel_dist");
    let ours_disp: Vec<f32> = f.edge.chunks(4).flat_map(|e| e[..3].to_vec()).collect();
    let ours_dist: Vec<f32> = f.edge.chunks(4).map(|e| e[3]).collect();
    let errs = [
        relative(&ours_vel, &vel),
        relative(&ours_bound, &bound),
        relative(&ours_disp, &disp),
        relative(&ours_dist, &dist),
    ];
    let shown: Vec<String> = errs.iter().map(|e| format!("{e:.2e}")).collect();
    eprintln!("features vs LagrangeBench (velocities, walls, displacements, distances): {shown:?}");
    assert!(errs.iter().all(|&e| e <= 1e-6), "{errs:?}");

    let fwd = forward_cpu(&s.gns, &s.frames, &s.types, &s.graph);
    let (acc, _) = fx.f32s("acc");
    let e_acc = relative(&fwd.acc, &acc);
    let next = integrate(&s.gns, &s.frames, &fwd.acc);
    let (want_next, _) = fx.f32s("next_position");
    let fluid: Vec<usize> = (0..n).filter(|&i| s.types[i] == 0).collect();
    let ours_next: Vec<f32> = fluid.iter().flat_map(|&i| next[i]).collect();
    let want_next: Vec<f32> = fluid
        .iter()
        .flat_map(|&i| want_next[3 * i..3 * i + 3].to_vec())
        .collect();
    let e_next = relative(&ours_next, &want_next);
    eprintln!(
        "CPU twin vs LagrangeBench (f64): acceleration {e_acc:.2e} relative (LagrangeBench in f32: {}), next positions {e_next:.2e}",
        fx.about("peer_f32_relative")
    );
    assert!(e_acc <= 1e-5, "acceleration {e_acc}");
    assert!(e_next <= 1e-6, "next positions {e_next}");
}

#[test]
fn cpu_twin_gradients_match_jax() {
    let fx = Fixture::load("gns_forward.safetensors");
    let s = scene(&fx);
    let g = Fixture::load("gns_grads.safetensors");
    let step = g.about("grad_row_step").as_u64().expect("grad_row_step") as usize;
    let (w, _) = g.f32s("loss_weights");
    let fwd = forward_cpu(&s.gns, &s.frames, &s.types, &s.graph);
    let grads = backward_cpu(&s.gns, &fwd, &s.types, &s.graph, &w);
    let mut worst = (0.0f64, String::new());
    let shapes = s.gns.config.parameter_shapes();
    assert_eq!(grads.len(), shapes.len(), "a gradient for every parameter");
    for (name, shape) in &shapes {
        let (want, wshape) = g.f32s(&format!("grad.{name}"));
        let ours = &grads[name];
        let ours: Vec<f32> = if wshape != *shape {
            // Every `step`-th input row of the processor's weights.
            assert_eq!(wshape, vec![shape[0].div_ceil(step), shape[1]], "{name}");
            ours.chunks(shape[1])
                .step_by(step)
                .flatten()
                .copied()
                .collect()
        } else {
            ours.clone()
        };
        let e = relative_l2(&ours, &want);
        if std::env::var_os("GNS_GRAD_LIST").is_some() {
            eprintln!("{e:.2e} {name}");
        }
        if e > worst.0 {
            worst = (e, name.clone());
        }
    }
    eprintln!(
        "CPU twin gradients vs JAX: worst relative L2 {:.2e} ({}) over {} tensors (LagrangeBench in f32: {})",
        worst.0,
        worst.1,
        shapes.len(),
        g.about("peer_f32_grad_worst")
    );
    assert!(worst.0 <= 1e-4, "{worst:?}");
}

#[test]
fn model_files_round_trip_and_bad_ones_name_the_file_and_tensor() {
    let fx = Fixture::load("gns_forward.safetensors");
    let s = scene(&fx);
    let bytes = s.gns.to_bytes();
    let path = Path::new("model.safetensors");
    let net = Architectures::builtin()
        .from_bytes(&bytes, path)
        .expect("loads");
    assert_eq!(net.architecture(), GNS);
    assert_eq!(Gns::from_bytes(&bytes, path).unwrap(), s.gns);

    // Missing statistics.
    let mut config = s.gns.config.to_json();
    config.as_object_mut().unwrap().remove("vel_std");
    let mut meta = s.gns.metadata();
    meta.insert(CONFIG_KEY.into(), config.to_string());
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> =
        st.tensors().into_iter().collect();
    let no_stats = safetensors::serialize(views.clone(), Some(meta)).unwrap();
    let err = Gns::from_bytes(&no_stats, Path::new("no_stats.safetensors")).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, WeightsError::Metadata { .. }), "{msg}");
    assert!(
        msg.contains("no_stats.safetensors") && msg.contains("vel_std"),
        "{msg}"
    );

    // A misshapen tensor.
    let bad_name = "processor.3.edge.linear_0.w";
    let data = vec![0u8; 4 * 10];
    let misshapen: Vec<(String, safetensors::tensor::TensorView<'_>)> = views
        .iter()
        .map(|(n, v)| {
            if n == bad_name {
                let t = safetensors::tensor::TensorView::new(
                    safetensors::Dtype::F32,
                    vec![2, 5],
                    &data,
                )
                .unwrap();
                (n.clone(), t)
            } else {
                (n.clone(), v.clone())
            }
        })
        .collect();
    let bad = safetensors::serialize(misshapen, Some(s.gns.metadata())).unwrap();
    let err = Architectures::builtin()
        .from_bytes(&bad, Path::new("bad.safetensors"))
        .err()
        .expect("refused");
    let msg = err.to_string();
    assert!(
        msg.contains("bad.safetensors") && msg.contains(bad_name) && msg.contains("[384, 128]"),
        "{msg}"
    );
}

/// The fixture's scene as a state: the fluid's frames and the static wall nodes.
fn state(s: &Scene) -> GnsState {
    let nf = s.types.iter().filter(|&&t| t == 0).count();
    assert!(s.types[..nf].iter().all(|&t| t == 0), "fluid first");
    let last = &s.frames[s.frames.len() - 1];
    for f in &s.frames {
        assert_eq!(&f[nf..], &last[nf..], "the walls stand still");
    }
    GnsState {
        frames: s.frames.iter().map(|f| f[..nf].to_vec()).collect(),
        boundary: last[nf..].to_vec(),
    }
}

#[test]
fn gpu_forward_matches_lagrangebench_and_the_cpu_twin() {
    let fx = Fixture::load("gns_forward.safetensors");
    let s = scene(&fx);
    let gpu = lf_test_support::gpu();
    let st = state(&s);
    let mut sim = GpuSimulator::from_state(&gpu, &s.gns, &st);
    let acc = sim.acceleration().expect("forward");
    let mut lists = sim.neighbour_lists();
    for i in 0..lists.rows() {
        let r = lists.row_splits[i] as usize..lists.row_splits[i + 1] as usize;
        lists.index[r].sort_unstable();
    }
    assert_eq!(
        lists, s.graph.csr,
        "the GPU's lists, each row sorted, are jax_md's"
    );
    let (want, _) = fx.f32s("acc");
    let twin = forward_cpu(&s.gns, &s.frames, &s.types, &s.graph).acc;
    let (e_ref, e_twin) = (relative(&acc, &want), relative(&acc, &twin));

    sim.step().expect("step");
    let nf = st.positions().len();
    let (next, _) = fx.f32s("next_position");
    let got: Vec<f32> = sim.positions().into_iter().flatten().collect();
    let e_next = relative(&got, &next[..3 * nf]);
    let v = sim.velocities();
    let cpu_next = lfluids::sim::gns::cpu::step_cpu(&s.gns, &st);
    let e_v = relative(
        &v.into_iter().flatten().collect::<Vec<_>>(),
        &cpu_next
            .velocities(s.gns.config.dt)
            .into_iter()
            .flatten()
            .collect::<Vec<_>>(),
    );
    eprintln!(
        "GPU vs LagrangeBench: acceleration {e_ref:.2e} relative, next positions {e_next:.2e}; vs the CPU twin: acceleration {e_twin:.2e}, velocities after the step {e_v:.2e}"
    );
    assert!(
        e_ref <= 1e-5 && e_twin <= 1e-5,
        "acceleration {e_ref} {e_twin}"
    );
    assert!(e_next <= 1e-6, "next positions {e_next}");
    assert!(e_v <= 1e-4, "velocities {e_v}");
}

/// Through the trait as `lf` runs it: a model file, a [`ParticleSet`] (velocities in
/// length/s, the history at the one velocity), the GPU's steps against the CPU twin's.
#[test]
fn network_trait_steps_on_gpu_match_the_cpu_twin() {
    let fx = Fixture::load("gns_forward.safetensors");
    let s = scene(&fx);
    let st = state(&s);
    let net = Architectures::builtin()
        .from_bytes(&s.gns.to_bytes(), Path::new("gns.safetensors"))
        .expect("loads");
    let dt = net.dt();
    let v = st.velocities(dt);
    let set = lfluids::sim::ParticleSet {
        boundary_positions: &st.boundary,
        boundary_normals: &[],
        positions: st.positions(),
        velocities: &v,
    };
    let (x_cpu, v_cpu) = net.step_cpu(set);
    let gpu = lf_test_support::gpu();
    let mut sim = net.simulator(&gpu, set).expect("simulator");
    assert_eq!(sim.n_fluid(), st.positions().len());
    sim.step().expect("step");
    let flat = |p: Vec<[f32; 3]>| p.into_iter().flatten().collect::<Vec<f32>>();
    let (ex, ev) = (
        relative(&flat(sim.positions()), &flat(x_cpu)),
        relative(&flat(sim.velocities()), &flat(v_cpu)),
    );
    eprintln!("trait step, GPU vs CPU twin: positions {ex:.2e}, velocities {ev:.2e}");
    assert!(ex <= 1e-6 && ev <= 1e-4, "{ex} {ev}");
}

#[test]
fn gpu_gradients_match_jax_and_the_cpu_twin() {
    let fx = Fixture::load("gns_forward.safetensors");
    let s = scene(&fx);
    let g = Fixture::load("gns_grads.safetensors");
    let step = g.about("grad_row_step").as_u64().expect("grad_row_step") as usize;
    let (w, _) = g.f32s("loss_weights");
    let gpu = lf_test_support::gpu();
    let mut sim = GpuSimulator::from_state(&gpu, &s.gns, &state(&s));
    let (acc, grads) = sim.gradients(&w).expect("backward");
    let (want_acc, _) = fx.f32s("acc");
    assert!(relative(&acc, &want_acc) <= 1e-5);
    let fwd = forward_cpu(&s.gns, &s.frames, &s.types, &s.graph);
    let twin = backward_cpu(&s.gns, &fwd, &s.types, &s.graph, &w);
    let shapes = s.gns.config.parameter_shapes();
    assert_eq!(grads.len(), shapes.len(), "a gradient for every parameter");
    let (mut worst_ref, mut worst_twin) = ((0.0f64, String::new()), (0.0f64, String::new()));
    for (name, shape) in &shapes {
        let (want, wshape) = g.f32s(&format!("grad.{name}"));
        let ours = &grads[name];
        let e_twin = relative_l2(ours, &twin[name]);
        let ours: Vec<f32> = if wshape != *shape {
            ours.chunks(shape[1])
                .step_by(step)
                .flatten()
                .copied()
                .collect()
        } else {
            ours.clone()
        };
        let e_ref = relative_l2(&ours, &want);
        if e_ref > worst_ref.0 {
            worst_ref = (e_ref, name.clone());
        }
        if e_twin > worst_twin.0 {
            worst_twin = (e_twin, name.clone());
        }
    }
    eprintln!(
        "GPU gradients: vs JAX worst relative L2 {:.2e} ({}), vs the CPU twin {:.2e} ({})",
        worst_ref.0, worst_ref.1, worst_twin.0, worst_twin.1
    );
    assert!(worst_ref.0 <= 1e-4, "{worst_ref:?}");
    assert!(worst_twin.0 <= 1e-4, "{worst_twin:?}");
}

/// DeepMind's convention (3 linear layers per MLP, graph_nets' input order, the other
/// displacement sign) at a small latent: the GPU forward and backward against the CPU twin
/// (LagrangeBench pins only its own convention).
#[test]
fn deepmind_convention_gpu_matches_the_cpu_twin() {
    let fx = Fixture::load("gns_forward.safetensors");
    let s = scene(&fx);
    let mut v = s.gns.config.to_json();
    for k in [
        "relative_displacement",
        "concat_order",
        "mlp_layers",
        "noise_std",
    ] {
        v.as_object_mut().unwrap().remove(k);
    }
    v["convention"] = "deepmind".into();
    v["latent"] = 16.into();
    v["blocks"] = 3.into();
    let config = GnsConfig::from_json(&v).expect("config");
    assert_eq!(config.mlp_layers, 3);
    let gns = Gns::seeded(config, 7);
    let twin = forward_cpu(&gns, &s.frames, &s.types, &s.graph);
    let w: Vec<f32> = (0..twin.acc.len())
        .map(|i| ((i * 37 % 11) as f32 - 5.0) / 5.0)
        .collect();
    let g_twin = backward_cpu(&gns, &twin, &s.types, &s.graph, &w);
    let gpu = lf_test_support::gpu();
    let mut sim = GpuSimulator::from_state(&gpu, &gns, &state(&s));
    let acc = sim.acceleration().expect("forward");
    let (acc2, grads) = sim.gradients(&w).expect("backward");
    assert_eq!(acc, acc2, "the forward with a tape is the forward");
    let e_acc = relative(&acc, &twin.acc);
    let worst = grads
        .iter()
        .map(|(n, g)| (relative_l2(g, &g_twin[n]), n.clone()))
        .fold((0.0, String::new()), |a, b| if b.0 > a.0 { b } else { a });
    eprintln!(
        "DeepMind convention, GPU vs CPU twin: acceleration {e_acc:.2e}, gradients {:.2e} ({})",
        worst.0, worst.1
    );
    assert_eq!(grads.len(), g_twin.len());
    assert!(e_acc <= 1e-5 && worst.0 <= 1e-4, "{e_acc} {worst:?}");
}
