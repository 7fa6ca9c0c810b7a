//! The paper's layers (docs/design/cconv.md, "One network step", steps 3–4), recorded one
//! layer at a time: layer 0 writes
//! `h0 = concat(conv0_obstacle(n_b), conv0_fluid(F0), dense0_fluid(F0))`, layer i ≥ 1
//! writes `h_i = conv_i(relu(h_{i-1})) + dense_i(relu(h_{i-1})) [+ h_{i-1}]`. Shared by the
//! simulator's step and the training graph's forward.

use lf_gpu::{Gpu, GpuBuf, wgpu};
use lf_nn::{
    CConvGeometry, CConvInputs, CConvLayer, CConvOptions, ConvPath, Dense, GemmEpilogue, MatView,
};

use crate::{NetworkConfig, Weights};

/// The CConv options of every layer of the paper's network, for `cin → cout`.
pub fn conv_options(config: &NetworkConfig, cin: usize, cout: usize) -> CConvOptions {
    CConvOptions {
        extent: config.filter_extent(),
        kernel_size: config.kernel_size,
        ..CConvOptions::dlf(cin, cout)
    }
}

/// What the layers of one step read and write.
pub struct LayerInputs<'a> {
    pub n: usize,
    /// x* of every fluid particle (input and output positions of the fluid convs).
    pub x_star: &'a GpuBuf<[f32; 4]>,
    /// `F0 = [1, v*]`, `[n, 4]`.
    pub feat0: &'a GpuBuf<f32>,
    /// Fluid→fluid lists at x* and their geometry (shared by every fluid conv).
    pub ff_row_splits: &'a GpuBuf<u32>,
    pub ff_index: &'a GpuBuf<u32>,
    pub ff_geometry: &'a CConvGeometry,
    /// Boundary points, their normals (`[m, 3]`) and the boundary→fluid lists.
    pub boundary_positions: &'a GpuBuf<[f32; 4]>,
    pub boundary_normals: &'a GpuBuf<f32>,
    pub bf_row_splits: &'a GpuBuf<u32>,
    pub bf_index: &'a GpuBuf<u32>,
    /// Every layer's output: `h0 [n, 3·C0]`, then `[n, channels[i]]`.
    pub h: &'a [&'a GpuBuf<f32>],
}

/// A conv and a dense layer fed the same input.
struct Pair {
    conv: CConvLayer,
    dense: Dense,
}

/// The paper's layers with their weights resident.
pub struct NetworkLayers {
    config: NetworkConfig,
    conv0_fluid: CConvLayer,
    conv0_obstacle: CConvLayer,
    dense0_fluid: Dense,
    pairs: Vec<Pair>,
}

impl NetworkLayers {
    pub fn new(gpu: &Gpu, w: &Weights) -> Self {
        let config = w.config.clone();
        let ch = &config.layer_channels;
        let conv = |name: &str, cin, cout| {
            CConvLayer::new(
                gpu,
                conv_options(&config, cin, cout),
                w.get(&format!("{name}.kernel")),
                w.get(&format!("{name}.bias")),
            )
        };
        let dense = |name: &str, cin, cout| {
            Dense::new(
                gpu,
                w.get(&format!("{name}.weight")),
                w.get(&format!("{name}.bias")),
                cin,
                cout,
            )
        };
        let pairs = (1..ch.len())
            .map(|i| {
                let (cin, cout) = (Self::inputs(&config, i), ch[i]);
                Pair {
                    conv: conv(&format!("conv{i}"), cin, cout),
                    dense: dense(&format!("dense{i}"), cin, cout),
                }
            })
            .collect();
        Self {
            conv0_fluid: conv("conv0_fluid", 4, ch[0]),
            conv0_obstacle: conv("conv0_obstacle", 3, ch[0]),
            dense0_fluid: dense("dense0_fluid", 4, ch[0]),
            pairs,
            config,
        }
    }

    /// Input channels of layer `i ≥ 1`.
    /// Forces every conv's formulation (default [`ConvPath::Auto`]).
    pub fn set_conv_path(&mut self, path: ConvPath) {
        self.conv0_fluid.set_path(path);
        self.conv0_obstacle.set_path(path);
        for p in &mut self.pairs {
            p.conv.set_path(path);
        }
    }

    /// The convs (by weight name) whose last forward summed in the transform-then-gather
    /// order; the CPU twin takes the same order for them ([`crate::cpu::ConvOrder`]).
    pub fn transform_convs(&self) -> crate::cpu::ConvOrder {
        let mut names = Vec::new();
        for (name, c) in [
            ("conv0_fluid", &self.conv0_fluid),
            ("conv0_obstacle", &self.conv0_obstacle),
        ] {
            if c.took_transform() {
                names.push(name.to_string());
            }
        }
        for (i, p) in self.pairs.iter().enumerate() {
            if p.conv.took_transform() {
                names.push(format!("conv{}", i + 1));
            }
        }
        crate::cpu::ConvOrder { transform: names }
    }

    pub fn inputs(config: &NetworkConfig, i: usize) -> usize {
        let ch = &config.layer_channels;
        if i == 1 { 3 * ch[0] } else { ch[i - 1] }
    }

    /// Layers in all, the first (concat) included.
    pub fn count(&self) -> usize {
        1 + self.pairs.len()
    }

    /// The options every fluid conv's geometry is computed with (conv0_fluid's).
    pub fn fluid_options(&self) -> &CConvOptions {
        &self.conv0_fluid.opts
    }

    /// Uploads new weights in place (an optimiser step).
    pub fn set_weights(&mut self, gpu: &Gpu, w: &Weights) {
        assert_eq!(w.config, self.config, "weights of another network");
        let conv = |l: &mut CConvLayer, name: &str| {
            l.set_weights(
                gpu,
                w.get(&format!("{name}.kernel")),
                w.get(&format!("{name}.bias")),
            )
        };
        conv(&mut self.conv0_fluid, "conv0_fluid");
        conv(&mut self.conv0_obstacle, "conv0_obstacle");
        let dense = |l: &mut Dense, name: &str| {
            l.set_weights(
                gpu,
                w.get(&format!("{name}.weight")),
                w.get(&format!("{name}.bias")),
            )
        };
        dense(&mut self.dense0_fluid, "dense0_fluid");
        for (i, p) in self.pairs.iter_mut().enumerate() {
            conv(&mut p.conv, &format!("conv{}", i + 1));
            dense(&mut p.dense, &format!("dense{}", i + 1));
        }
    }

    /// Records layer `i` into `pass`. Uniforms are written at record time: record each
    /// layer once per submission.
    pub fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        i: usize,
        inp: &LayerInputs<'_>,
    ) {
        let n = inp.n;
        let fluid = |inp_features| CConvInputs {
            inp_positions: inp.x_star,
            inp_features,
            out_positions: inp.x_star,
            n_out: n,
            row_splits: inp.ff_row_splits,
            index: inp.ff_index,
            geometry: Some(inp.ff_geometry),
        };
        if i == 0 {
            // h0 = concat(obstacle conv, fluid conv, dense): the paper's channel order.
            let c0 = self.config.layer_channels[0];
            let (h0, w0) = (inp.h[0], 3 * c0);
            let plain = GemmEpilogue::default();
            let obstacle = CConvInputs {
                inp_positions: inp.boundary_positions,
                inp_features: MatView::full(inp.boundary_normals, 3),
                out_positions: inp.x_star,
                n_out: n,
                row_splits: inp.bf_row_splits,
                index: inp.bf_index,
                geometry: None,
            };
            let f0 = MatView::full(inp.feat0, 4);
            self.conv0_obstacle
                .record(gpu, pass, &obstacle, MatView::slice(h0, w0, 0), &plain);
            self.conv0_fluid
                .record(gpu, pass, &fluid(f0), MatView::slice(h0, w0, c0), &plain);
            self.dense0_fluid
                .record(gpu, pass, f0, n, MatView::slice(h0, w0, 2 * c0), &plain);
            return;
        }
        let p = &mut self.pairs[i - 1];
        let (cin, cout) = (p.dense.in_features, p.dense.out_features);
        let x = MatView::full(inp.h[i - 1], cin);
        let out = MatView::full(inp.h[i], cout);
        let relu = GemmEpilogue {
            relu_a: true,
            ..Default::default()
        };
        let sum = GemmEpilogue {
            relu_a: true,
            accumulate: true,
            residual: (cin == cout).then_some(x),
        };
        p.conv.record(gpu, pass, &fluid(x), out, &relu);
        p.dense.record(gpu, pass, x, n, out, &sum);
    }
}
