//! A new architecture is one module: this file adds a toy network (a per-particle dense
//! layer from velocity to acceleration, no neighbours) through `lf_sim::Network` alone,
//! registers it by the name its model file carries, and runs it on the GPU against its CPU
//! twin and through the same metrics `lf eval` and `lf train`'s validation use.

mod common;

use std::path::Path;

use lfluids::gpu::{Gpu, GpuBuf};
use lfluids::nn::{Dense, GemmEpilogue, MatView, dense_cpu};
use lfluids::sim::{
    ARCHITECTURE_FIELD, Architectures, CONFIG_KEY, Network, ParticleSet, SimError, Simulate,
    WeightsError,
};
use lfluids::train::dataset::Scene;
use lfluids::train::metrics::{sequence_rollout, window_errors};

const TOY: &str = "toy-dense";
const DT: f32 = 0.02;
const G: [f32; 3] = [0.0, -9.81, 0.0];

/// `a = W·v + b` per particle, then `v' = v + dt·(g + a)`, `x' = x + dt·v'`.
struct ToyDense {
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl ToyDense {
    fn advance(&self, x: &[[f32; 3]], v: &[[f32; 3]], a: &[f32]) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let v1: Vec<[f32; 3]> = (v.iter().enumerate())
            .map(|(i, v)| [0, 1, 2].map(|k| v[k] + DT * (G[k] + a[3 * i + k])))
            .collect();
        let x1 = (x.iter().zip(&v1))
            .map(|(x, v)| [0, 1, 2].map(|k| x[k] + DT * v[k]))
            .collect();
        (x1, v1)
    }

    fn to_bytes(&self) -> Vec<u8> {
        fn t<'a>(
            name: &str,
            shape: Vec<usize>,
            data: &'a [f32],
        ) -> (String, safetensors::tensor::TensorView<'a>) {
            let bytes = bytemuck::cast_slice(data);
            (
                name.to_string(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape, bytes)
                    .unwrap(),
            )
        }
        let views = vec![
            t("weight", vec![3, 3], &self.weight),
            t("bias", vec![3], &self.bias),
        ];
        let config = serde_json::json!({ ARCHITECTURE_FIELD: TOY }).to_string();
        let meta = std::collections::HashMap::from([(CONFIG_KEY.to_string(), config)]);
        safetensors::serialize(views, Some(meta)).unwrap()
    }

    fn load(bytes: &[u8], path: &Path) -> Result<Box<dyn Network>, WeightsError> {
        let st =
            safetensors::SafeTensors::deserialize(bytes).map_err(|e| WeightsError::Format {
                path: path.to_owned(),
                message: e.to_string(),
            })?;
        let get = |name: &str, len: usize| -> Result<Vec<f32>, WeightsError> {
            let v = st.tensor(name).ok().filter(|v| v.data().len() == 4 * len);
            let v = v.ok_or_else(|| WeightsError::Tensor {
                path: path.to_owned(),
                name: name.into(),
                message: format!("expected {len} f32"),
            })?;
            Ok(bytemuck::pod_collect_to_vec(v.data()))
        };
        Ok(Box::new(ToyDense {
            weight: get("weight", 9)?,
            bias: get("bias", 3)?,
        }))
    }
}

impl Network for ToyDense {
    fn architecture(&self) -> &'static str {
        TOY
    }
    fn config_json(&self) -> serde_json::Value {
        serde_json::json!({"dt": DT})
    }
    fn dt(&self) -> f32 {
        DT
    }
    fn particle_radius(&self) -> f32 {
        0.025
    }
    fn simulator<'g>(
        &self,
        gpu: &'g Gpu,
        set: ParticleSet<'_>,
    ) -> Result<Box<dyn Simulate + 'g>, SimError> {
        let mut sim = ToySim {
            gpu,
            dense: Dense::new(gpu, &self.weight, &self.bias, 3, 3),
            x: gpu.zeros("toy x", 0),
            host: (Vec::new(), Vec::new()),
            net: ToyDense {
                weight: self.weight.clone(),
                bias: self.bias.clone(),
            },
        };
        sim.set_fluid(set.positions, set.velocities);
        Ok(Box::new(sim))
    }
    fn step_cpu(&self, set: ParticleSet<'_>) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let v: Vec<f32> = set.velocities.iter().flatten().copied().collect();
        let a = dense_cpu(
            &v,
            set.velocities.len(),
            &self.weight,
            &self.bias,
            3,
            3,
            false,
        );
        self.advance(set.positions, set.velocities, &a)
    }
    fn integrate_cpu(&self, set: ParticleSet<'_>) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        self.advance(
            set.positions,
            set.velocities,
            &vec![0.0; 3 * set.positions.len()],
        )
    }
}

/// The toy's state: the dense layer runs on the GPU (the engine's GEMM); the integration
/// is on the host, which a toy may afford.
struct ToySim<'g> {
    gpu: &'g Gpu,
    dense: Dense,
    x: GpuBuf<[f32; 4]>,
    host: (Vec<[f32; 3]>, Vec<[f32; 3]>),
    net: ToyDense,
}

impl Simulate for ToySim<'_> {
    fn step(&mut self) -> Result<(), SimError> {
        let n = self.host.0.len();
        let v: Vec<f32> = self.host.1.iter().flatten().copied().collect();
        let (vb, ab) = (
            self.gpu.upload("toy v", &v),
            self.gpu.zeros::<f32>("toy a", 3 * n),
        );
        let mut enc = self.gpu.encoder();
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            let epi = GemmEpilogue {
                relu_a: false,
                accumulate: false,
                residual: None,
            };
            self.dense.record(
                self.gpu,
                &mut pass,
                MatView::full(&vb, 3),
                n,
                MatView::full(&ab, 3),
                &epi,
            );
        }
        self.gpu.submit(enc);
        let a = self.gpu.read(&ab);
        let (x, v) = self.net.advance(&self.host.0, &self.host.1, &a);
        self.set_fluid(&x, &v);
        Ok(())
    }
    fn set_fluid(&mut self, positions: &[[f32; 3]], velocities: &[[f32; 3]]) {
        let rows: Vec<[f32; 4]> = positions.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect();
        self.x = self.gpu.upload("toy x", &rows);
        self.host = (positions.to_vec(), velocities.to_vec());
    }
    fn n_fluid(&self) -> usize {
        self.host.0.len()
    }
    fn positions_buffer(&self) -> &GpuBuf<[f32; 4]> {
        &self.x
    }
    fn positions(&self) -> Vec<[f32; 3]> {
        self.gpu
            .read(&self.x)
            .iter()
            .map(|p| [p[0], p[1], p[2]])
            .collect()
    }
    fn velocities(&self) -> Vec<[f32; 3]> {
        self.host.1.clone()
    }
}

fn toy_scene() -> Scene {
    let x0: Vec<[f32; 3]> = (0..40)
        .map(|i| [(i % 5) as f32 * 0.05, 1.0 + (i / 5) as f32 * 0.05, 0.0])
        .collect();
    let v0: Vec<[f32; 3]> = (0..40).map(|i| [0.1 * (i % 3) as f32, 0.0, -0.2]).collect();
    let (mut positions, mut velocities) = (vec![x0], vec![v0]);
    for _ in 0..4 {
        let (x, v) = (positions.last().unwrap(), velocities.last().unwrap());
        let v1: Vec<[f32; 3]> = v.iter().map(|v| [v[0], v[1] + DT * G[1], v[2]]).collect();
        let x1 = x
            .iter()
            .zip(&v1)
            .map(|(x, v)| [0, 1, 2].map(|k| x[k] + DT * v[k]))
            .collect();
        positions.push(x1);
        velocities.push(v1);
    }
    Scene {
        path: "toy".into(),
        positions,
        velocities,
        box_positions: vec![[0.0, 0.0, 0.0], [1.0, 3.0, 1.0]],
        box_normals: vec![[0.0, 1.0, 0.0]; 2],
    }
}

#[test]
fn a_toy_network_added_through_the_trait_runs_everywhere_a_network_does() {
    let toy = ToyDense {
        weight: vec![-0.5, 0.1, 0.0, 0.0, -0.5, 0.2, 0.3, 0.0, -0.5],
        bias: vec![0.01, 0.02, -0.03],
    };
    let dir = std::env::temp_dir().join(format!("lf-toy-net-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("toy.safetensors");
    std::fs::write(&file, toy.to_bytes()).unwrap();

    // The model file names its architecture: the built-in set refuses it by name, a set
    // with the toy registered loads it.
    let unknown = Architectures::builtin()
        .load(&file)
        .err()
        .expect("not built in")
        .to_string();
    assert!(
        unknown.contains("architecture `toy-dense`") && unknown.contains("cconv"),
        "{unknown}"
    );
    let mut archs = Architectures::builtin();
    archs.register(TOY, ToyDense::load);
    let net = archs.load(&file).unwrap();
    assert_eq!(net.architecture(), TOY);

    // The GPU step against the CPU twin.
    let gpu = common::gpu();
    let scene = toy_scene();
    let mut sim = net.simulator(&gpu, scene.frame(0)).unwrap();
    sim.step().unwrap();
    let (x_cpu, _) = net.step_cpu(scene.frame(0));
    let x_gpu = sim.positions();
    let err = x_gpu
        .iter()
        .zip(&x_cpu)
        .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs()))
        .fold(0.0f32, f32::max);
    assert!(err < 1e-6, "GPU and CPU twin differ by {err}");

    // The same metrics as `lf eval` and the trainer's validation.
    let e = window_errors(&gpu, net.as_ref(), &scene, 1).unwrap();
    assert_eq!(e.windows, 3);
    assert!(e.n1 > 0.0 && e.n1_gravity < 1e-6, "{e:?}");
    let s = sequence_rollout(&gpu, net.as_ref(), &scene, 5).unwrap();
    assert_eq!(s.frames, 4);
    std::fs::remove_dir_all(&dir).unwrap();
}
