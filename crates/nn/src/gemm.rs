//! The GEMM every layer ends in (`shaders/gemm.wgsl`):
//! `out[r, o] = [out_old +] ((Σ_t relu?(A[r,t])·B[t,o]) [/ψ_r] + bias[o]) [+ residual[r,o]]`,
//! with `t` summed in ascending order (no split-K) so rounding stays close to Open3D's.
//! A, out and residual are [`MatView`]s (row stride + column offset), so layers read
//! and write channel slices of concatenated feature buffers.

use std::sync::OnceLock;

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, ParamSlot, Shader, TexelRows, Variant, wgpu};

use crate::MatView;

pub use crate::cpu::{CpuView, gemm_cpu};

const GEMM_TEMPLATE: Shader = lf_gpu::shader!("gemm");

/// How the GEMM reads A (`gemm.wgsl`'s `A_VEC4` and `A_TEXELS`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ALoad {
    /// Scalar storage loads (any stride and offset).
    Scalar,
    /// `array<vec4<f32>>` storage loads (4-aligned rows).
    Vec4,
    /// Texels of a [`TexelRows`] holding the same floats (4-aligned rows).
    Texels,
}

/// `gemm.wgsl`'s `{{ACC}}`: the accumulation with every tile index unrolled into named
/// variables. Same products, same ascending-t sums as [`gemm_cpu`]; lavapipe keeps
/// named vectors in registers but spills indexed arrays, which measured 2× slower.
/// With `sg` lanes per subgroup (0: off), the `4·tnv` B vec4s of each 4-step block are
/// loaded once per subgroup, lane `l` fetching vec4s `l, l + sg, ..`, and handed to every
/// lane by `subgroupBroadcast`: B is the same for all lanes of a workgroup (its column
/// tile comes from the workgroup id), and lavapipe fetches a lane-uniform texel once per
/// lane, so this does `sg` times fewer B fetches for the same values.
fn unrolled_accumulation(tm: u32, tnv: u32, sg: u32) -> String {
    use std::fmt::Write;
    let (rows, cols) = (0..tm, 0..tnv);
    let mut s = String::new();
    for r in rows.clone() {
        let _ = writeln!(
            s,
            "    let ab{r} = (P.a_row0 + min(row_base + {r}u * 64u, P.m - 1u)) * P.a_stride + P.a_offset;"
        );
        for v in cols.clone() {
            let _ = writeln!(s, "    var acc{r}_{v} = vec4<f32>(0.0);");
        }
    }
    s.push_str("    let bcol = ct * TNV;\n    let lo = P.relu_floor;\n    let k4 = P.k & ~3u;\n    var t = 0u;\n");
    s.push_str("    for (; t < k4; t += 4u) {\n");
    for r in rows.clone() {
        let _ = writeln!(
            s,
            "        let a{r} = max(load_a4(ab{r} + t), vec4<f32>(lo));"
        );
    }
    let block = 4 * tnv; // B vec4s per 4-step block, `q = u·tnv + v`
    if sg > 0 {
        for h in 0..block.div_ceil(sg) {
            // Lanes past the block's end fetch its last vec4 again (never broadcast).
            let _ = writeln!(
                s,
                "        let q{h} = min(sgl + {}u, {}u);\n        let sb{h} = load_b((t + q{h} / {tnv}u) * P.nv4 + bcol + q{h} % {tnv}u);",
                sg * h,
                block - 1
            );
        }
    }
    for (u, c) in ["x", "y", "z", "w"].iter().enumerate() {
        for v in cols.clone() {
            let q = u as u32 * tnv + v;
            if let Some(h) = q.checked_div(sg) {
                let _ = writeln!(
                    s,
                    "        let b{u}_{v} = subgroupBroadcast(sb{h}, {}u);",
                    q % sg
                );
            } else {
                let _ = writeln!(
                    s,
                    "        let b{u}_{v} = load_b((t + {u}u) * P.nv4 + bcol + {v}u);"
                );
            }
        }
        for r in rows.clone() {
            for v in cols.clone() {
                let _ = writeln!(s, "        acc{r}_{v} = acc{r}_{v} + a{r}.{c} * b{u}_{v};");
            }
        }
    }
    s.push_str("    }\n    for (; t < P.k; t++) {\n");
    for v in cols.clone() {
        let _ = writeln!(s, "        let b{v} = load_b(t * P.nv4 + bcol + {v}u);");
    }
    for r in rows.clone() {
        let _ = writeln!(s, "        let a{r} = max(load_a1(ab{r} + t), lo);");
        for v in cols.clone() {
            let _ = writeln!(s, "        acc{r}_{v} = acc{r}_{v} + a{r} * b{v};");
        }
    }
    s.push_str("    }\n    var acc: array<vec4<f32>, TM * TNV>;\n");
    for r in rows {
        for v in cols.clone() {
            let _ = writeln!(s, "    acc[{}] = acc{r}_{v};", r * tnv + v);
        }
    }
    s
}

/// Register tile of one invocation: `tm` rows × `4·tnv` columns of `gemm.wgsl`, or with
/// `tiled` the workgroup-memory kernel `gemm_tiled.wgsl` (64×64 blocks, [`GemmVariant::TILED`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct GemmVariant {
    pub tm: u32,
    pub tnv: u32,
    pub tiled: bool,
    /// Register tiles: share B's loads across subgroups of this many lanes (0: each lane
    /// loads its own; needs [`Gpu::subgroup_size`] to be exactly this).
    pub subgroup: u32,
}

const GEMM_TILED: Shader = lf_gpu::shader!("gemm_tiled");

impl GemmVariant {
    /// The tiled kernel: 64 rows per workgroup (`tm` 1 × 64 lanes) and 64-column blocks
    /// (`tnv` 16), which is how the host sizes the dispatch and pads B.
    pub const TILED: GemmVariant = GemmVariant {
        tm: 1,
        tnv: 16,
        tiled: true,
        subgroup: 0,
    };

    /// A register-tiled variant of `gemm.wgsl`.
    pub const fn registers(tm: u32, tnv: u32) -> Self {
        GemmVariant {
            tm,
            tnv,
            tiled: false,
            subgroup: 0,
        }
    }

    /// This register tile with its B loads shared across subgroups of `sg` lanes.
    pub const fn sharing_b(self, sg: u32) -> Self {
        GemmVariant {
            subgroup: sg,
            ..self
        }
    }

    /// The tile for an adapter and output width `n`, every index unrolled into named
    /// registers. With a fixed subgroup size (lavapipe: 8) 4 rows × up to 32 columns per
    /// invocation, B's loads shared across the subgroup; without, 8 rows × up to 32.
    /// Measured on lavapipe, conv1's 2,730 × 6,144 × 64 with A as texels (`bench_conv1`
    /// with `LF_GEMM_COMPARE`, the tiles timed in turn in one process), a 2-core AMD EPYC
    /// host in a slow phase (2026-12-18): 8×32 own B 230–292 ms, 4×32 own B 202–226,
    /// **4×32 shared B 141–174**, 8×16 shared 142–187, 2×64 shared 142–187, 8×32 shared
    /// 255–273. Earlier, B in a storage buffer on another host: 8×32 20.6 GFLOP/s, 8×16
    /// 18.3, 4×32 16.0. B and bias are uniform across a workgroup (the column tile comes
    /// from the workgroup id), so only A rows are gathered. Real GPUs take the tiled
    /// kernel, whose loads coalesce; it is tested on lavapipe but has not been timed on a
    /// GPU (none was available).
    pub fn for_gpu_and_width(gpu: &Gpu, n: usize) -> Self {
        Self::for_adapter(gpu.is_software(), gpu.subgroup_size(), n)
    }

    fn for_adapter(software: bool, subgroup: Option<u32>, n: usize) -> Self {
        let tnv = n.div_ceil(4).clamp(1, 8) as u32;
        match (software, subgroup) {
            (true, Some(sg)) => Self::registers(4, tnv).sharing_b(sg),
            (true, None) => Self::registers(8, tnv),
            (false, _) => Self::TILED,
        }
    }

    /// The tile for a wide output on this adapter.
    pub fn for_gpu(gpu: &Gpu) -> Self {
        Self::for_gpu_and_width(gpu, 64)
    }

    /// The WGSL of this variant: `gemm.wgsl` with its tile and its A loads as `a` says.
    /// The tiled kernel reads A from storage only.
    pub fn shader(self, a: ALoad) -> Variant {
        self.shader_out(a, false)
    }

    /// As [`GemmVariant::shader`], with `out_texels` writing the output as texels
    /// (register tiles only; no accumulate, residual or ψ).
    pub fn shader_out(self, a: ALoad, out_texels: bool) -> Variant {
        if self.tiled {
            assert!(
                a != ALoad::Texels && !out_texels,
                "the tiled GEMM reads and writes buffers"
            );
            return GEMM_TILED.variant();
        }
        GEMM_TEMPLATE
            .variant()
            .set("TM", self.tm)
            .set("TNV", self.tnv)
            .define("A_VEC4", a == ALoad::Vec4)
            .define("A_TEXELS", a == ALoad::Texels)
            .define("OUT_TEXELS", out_texels)
            .define("SUBGROUP", self.subgroup > 0)
            .set(
                "ACC",
                unrolled_accumulation(self.tm, self.tnv, self.subgroup),
            )
    }

    /// Every shader [`GemmVariant::for_gpu_and_width`]'s tiles can request: any adapter
    /// kind, every subgroup size [`Gpu::subgroup_size`] returns, every width.
    #[cfg(test)]
    pub(crate) fn shader_variants() -> Vec<Variant> {
        let mut out = vec![Self::TILED.shader(ALoad::Scalar)];
        for sg in std::iter::once(None).chain((0..=6).map(|i| Some(1 << i))) {
            for tnv in 1..=8 {
                let tile = Self::for_adapter(true, sg, 4 * tnv);
                for a in [ALoad::Scalar, ALoad::Vec4, ALoad::Texels] {
                    for out_texels in [false, true] {
                        out.push(tile.shader_out(a, out_texels));
                    }
                }
            }
        }
        out
    }
}

/// Per-call options of the GEMM epilogue (and ReLU on the A operand as it is read).
#[derive(Clone, Copy, Default)]
pub struct GemmEpilogue<'a> {
    /// `relu(A)`: the paper applies ReLU to each layer's input.
    pub relu_a: bool,
    /// `out = out + (A·B + bias)`: sums of layers (conv + dense) need no extra kernel.
    pub accumulate: bool,
    /// `+ residual[r, o]`, added last (the paper's `(conv + dense) + h`).
    pub residual: Option<MatView<'a>>,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct Params {
    m: u32,
    k: u32,
    n: u32,
    nv4: u32,
    a_stride: u32,
    a_offset: u32,
    a_row0: u32,
    out_stride: u32,
    out_offset: u32,
    out_row0: u32,
    res_stride: u32,
    res_offset: u32,
    flags: u32,
    col_tiles: u32,
    relu_floor: f32,
    _pad: u32,
}

/// The padded B as the kernel reads it: a storage buffer for the workgroup-tiled kernel,
/// vec4 texels ([`TexelRows`]) for the register kernels. On lavapipe a storage-buffer
/// load loops over the SIMD lanes even at a lane-uniform offset; a texel fetch does not.
/// Measured on a 2-core AMD EPYC host (`bench_conv1`, conv1's 2,730 × 6,144 × 64):
/// 2.26–2.82 GFLOP/s with B in a storage buffer, where the rate grew with the FMAs per B
/// load (tiles of 8, 4 and 2 rows × 32 columns: 2.3, 1.6 and 1.0), and 5.9–7.6 GFLOP/s
/// with B as texels (8 × 32), the same bits.
enum BOperand {
    Buffer(GpuBuf<f32>),
    Texels(TexelRows),
}

impl BOperand {
    fn new(gpu: &Gpu, variant: GemmVariant, bp: &[f32]) -> Self {
        // (B past the texture limit, 4·1024·8192 floats, also exceeds the 128 MiB storage
        // binding every kernel is held to.)
        if variant.tiled {
            return BOperand::Buffer(gpu.upload("gemm.b", bp));
        }
        let b = TexelRows::new(gpu, "gemm.b", bp.len() / 4);
        b.write(gpu, bp);
        BOperand::Texels(b)
    }

    fn write(&self, gpu: &Gpu, bp: &[f32]) {
        match self {
            BOperand::Buffer(buf) => gpu.write(buf, bp),
            BOperand::Texels(t) => t.write(gpu, bp),
        }
    }

    fn binding(&self) -> wgpu::BindingResource<'_> {
        match self {
            BOperand::Buffer(buf) => buf.binding(),
            BOperand::Texels(t) => wgpu::BindingResource::TextureView(t.view()),
        }
    }
}

/// A GEMM with a fixed `B [k, n]` and `bias [n]`, uploaded once.
pub struct Gemm {
    pub k: usize,
    pub n: usize,
    variant: GemmVariant,
    nv4: usize,
    b: BOperand,
    bias: GpuBuf<f32>,
    dummy: GpuBuf<f32>,
    /// This variant's pipelines by A's load and whether the output is texels, each made
    /// once (composing a register tile costs ~20 µs; a step records dozens of GEMMs).
    pipelines: [[OnceLock<wgpu::ComputePipeline>; 2]; 3],
    /// One per chunk: a slot holds one set of parameters per submission.
    slots: Vec<ParamSlot<Params>>,
}

/// Which part of A and out one dispatch covers (chunking over rows).
pub(crate) struct Rows<'a> {
    pub a: AOperand<'a>,
    pub a_row0: usize,
    pub out: MatView<'a>,
    pub out_row0: usize,
    pub rows: usize,
    /// Per-row divisor ψ (indexed by the chunk-local row), for normalised convs.
    pub psi: Option<&'a GpuBuf<f32>>,
}

/// Where A's floats live: element `(r, c)` is float `r·stride + offset + c` of either.
pub enum AOperand<'a> {
    Buffer(MatView<'a>),
    /// Floats `4i..4i + 4` in texel `i` ([`ALoad::Texels`]); stride and offset 4-aligned.
    Texels {
        texels: &'a TexelRows,
        stride: u32,
        offset: u32,
    },
}

impl AOperand<'_> {
    fn stride_offset(&self) -> (u32, u32) {
        match self {
            AOperand::Buffer(v) => (v.stride, v.offset),
            AOperand::Texels { stride, offset, .. } => (*stride, *offset),
        }
    }
}

impl Gemm {
    /// `b` is `[k, n]` row-major, `bias` is `[n]`.
    pub fn new(gpu: &Gpu, b: &[f32], bias: &[f32], k: usize, n: usize) -> Self {
        Self::with_variant(gpu, b, bias, k, n, GemmVariant::for_gpu_and_width(gpu, n))
    }

    pub fn with_variant(
        gpu: &Gpu,
        b: &[f32],
        bias: &[f32],
        k: usize,
        n: usize,
        variant: GemmVariant,
    ) -> Self {
        assert_eq!(b.len(), k * n, "B must be [k, n]");
        assert_eq!(bias.len(), n, "bias must be [n]");
        assert!(
            variant.subgroup == 0
                || (!variant.tiled && gpu.subgroup_size() == Some(variant.subgroup)),
            "{variant:?}: shared B loads need the device's fixed subgroup size ({:?})",
            gpu.subgroup_size()
        );
        // Pad B's rows to whole column tiles so the kernel needs no bounds checks on B.
        let tile = 4 * variant.tnv as usize;
        let np = n.div_ceil(tile) * tile;
        let mut bp = vec![0.0f32; k * np];
        for t in 0..k {
            bp[t * np..t * np + n].copy_from_slice(&b[t * n..(t + 1) * n]);
        }
        let mut biasp = vec![0.0f32; np];
        biasp[..n].copy_from_slice(bias);
        let b = BOperand::new(gpu, variant, &bp);
        Self {
            k,
            n,
            variant,
            nv4: np / 4,
            b,
            bias: gpu.upload("gemm.bias", &biasp),
            dummy: gpu.zeros("gemm.dummy", 4),
            pipelines: Default::default(),
            slots: Vec::new(),
        }
    }

    pub fn variant(&self) -> GemmVariant {
        self.variant
    }

    /// Replaces `B [k, n]` and `bias [n]` in place (an optimiser step): the same padded
    /// layout as at construction, so bind groups stay valid.
    pub fn set_weights(&mut self, gpu: &Gpu, b: &[f32], bias: &[f32]) {
        let (k, n, np) = (self.k, self.n, 4 * self.nv4);
        assert_eq!(b.len(), k * n, "B must be [k, n]");
        assert_eq!(bias.len(), n, "bias must be [n]");
        let mut bp = vec![0.0f32; k * np];
        for t in 0..k {
            bp[t * np..t * np + n].copy_from_slice(&b[t * n..(t + 1) * n]);
        }
        let mut biasp = vec![0.0f32; np];
        biasp[..n].copy_from_slice(bias);
        self.b.write(gpu, &bp);
        gpu.write(&self.bias, &biasp);
    }

    /// Records `out[0..rows] (=|+=) relu?(a[0..rows])·B + bias (+ residual)`.
    pub fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        a: MatView<'_>,
        rows: usize,
        out: MatView<'_>,
        epi: &GemmEpilogue<'_>,
    ) {
        self.record_operand(gpu, pass, AOperand::Buffer(a), rows, out, epi);
    }

    /// As [`Gemm::record`] with A from either kind of operand.
    pub fn record_operand(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        a: AOperand<'_>,
        rows: usize,
        out: MatView<'_>,
        epi: &GemmEpilogue<'_>,
    ) {
        let r = Rows {
            a,
            a_row0: 0,
            out,
            out_row0: 0,
            rows,
            psi: None,
        };
        self.record_rows(gpu, pass, 0, &r, epi);
    }

    /// One dispatch using reusable slot `slot` (one per chunk): its uniform is rewritten
    /// only when the parameters change, its bind group only when the buffers change.
    /// A slot holds one set of parameters per submission, so record a slot once per submit.
    pub(crate) fn record_rows(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        slot: usize,
        r: &Rows<'_>,
        epi: &GemmEpilogue<'_>,
    ) {
        if r.rows == 0 {
            return;
        }
        let end = |(stride, offset): (u32, u32), row0: usize, cols: usize| {
            (row0 + r.rows - 1) * stride as usize + offset as usize + cols
        };
        let last =
            |v: &MatView<'_>, row0: usize, cols: usize| end((v.stride, v.offset), row0, cols);
        let (a_stride, a_offset) = r.a.stride_offset();
        let a_end = end((a_stride, a_offset), r.a_row0, self.k);
        let (pipeline, a) = self.a_pipeline(gpu, &r.a, a_end, false);
        let pipeline = &pipeline;
        assert!(
            last(&r.out, r.out_row0, self.n) <= r.out.buf.len,
            "out view exceeds its buffer"
        );
        if let Some(res) = &epi.residual {
            assert!(
                last(res, r.out_row0, self.n) <= res.buf.len,
                "residual view exceeds its buffer"
            );
        }
        if let Some(psi) = r.psi {
            assert!(r.rows <= psi.len);
        }
        let tile_cols = 4 * self.variant.tnv as usize;
        let col_tiles = self.n.div_ceil(tile_cols) as u32;
        let flags = (epi.relu_a as u32)
            | (epi.accumulate as u32) << 1
            | (epi.residual.is_some() as u32) << 2
            | (r.psi.is_some() as u32) << 3;
        let res = epi.residual.unwrap_or(MatView {
            buf: &self.dummy,
            stride: 0,
            offset: 0,
        });
        let params = Params {
            m: r.rows as u32,
            k: self.k as u32,
            n: self.n as u32,
            nv4: self.nv4 as u32,
            a_stride,
            a_offset,
            a_row0: r.a_row0 as u32,
            out_stride: r.out.stride,
            out_offset: r.out.offset,
            out_row0: r.out_row0 as u32,
            res_stride: res.stride,
            res_offset: res.offset,
            flags,
            col_tiles,
            relu_floor: if epi.relu_a { 0.0 } else { f32::MIN },
            _pad: 0,
        };
        while self.slots.len() <= slot {
            self.slots.push(ParamSlot::new(gpu, "gemm.params", params));
        }
        let psi = r.psi.unwrap_or(&self.dummy);
        let b = self.b.binding();
        let s = &mut self.slots[slot];
        s.set(gpu, params);
        let bind = s.bind(
            gpu,
            pipeline,
            &[
                a,
                b,
                self.bias.binding(),
                r.out.buf.binding(),
                res.buf.binding(),
                psi.binding(),
            ],
        );
        Self::dispatch(self.variant.tm, pass, pipeline, bind, r.rows, col_tiles);
    }

    /// The pipeline for A as `a` is (and for the output as texels or not), and A's
    /// binding, after checking that A's `a_end` floats fit it.
    fn a_pipeline<'b>(
        &self,
        gpu: &Gpu,
        a: &AOperand<'b>,
        a_end: usize,
        out_texels: bool,
    ) -> (wgpu::ComputePipeline, wgpu::BindingResource<'b>) {
        let (load, binding) = match a {
            AOperand::Buffer(v) => {
                assert!(a_end <= v.buf.len, "A view exceeds its buffer");
                let a4 = v.stride.is_multiple_of(4)
                    && v.offset.is_multiple_of(4)
                    && v.buf.len.is_multiple_of(4);
                let load = if a4 { ALoad::Vec4 } else { ALoad::Scalar };
                (load, v.buf.binding())
            }
            AOperand::Texels {
                texels,
                stride,
                offset,
            } => {
                assert!(
                    stride.is_multiple_of(4) && offset.is_multiple_of(4),
                    "A texels need 4-aligned rows"
                );
                assert!(a_end <= 4 * texels.capacity(), "A view exceeds its texels");
                (
                    ALoad::Texels,
                    wgpu::BindingResource::TextureView(texels.view()),
                )
            }
        };
        let pipeline = self.pipelines[load as usize][out_texels as usize]
            .get_or_init(|| gpu.pipeline(&self.variant.shader_out(load, out_texels), "main"))
            .clone();
        (pipeline, binding)
    }

    fn dispatch(
        tm: u32,
        pass: &mut wgpu::ComputePass<'_>,
        pipeline: &wgpu::ComputePipeline,
        bind: &wgpu::BindGroup,
        rows: usize,
        col_tiles: u32,
    ) {
        let rows_per_wg = 64 * tm as usize;
        let groups = col_tiles * rows.div_ceil(rows_per_wg) as u32;
        let (x, y) = if groups <= 65535 {
            (groups, 1)
        } else {
            (65535, groups.div_ceil(65535))
        };
        pass.set_pipeline(pipeline);
        pass.set_bind_group(0, bind, &[]);
        pass.dispatch_workgroups(x, y, 1);
    }

    /// Records `out[0..rows] = relu?(a[0..rows])·B + bias` into texels (`out` holding the
    /// dense `[rows, n]` result, `n % 4 == 0`), once per submission. Register
    /// tiles only (see [`GemmVariant::shader_out`]); the sums are those of
    /// [`Gemm::record_operand`] into a buffer.
    pub fn record_to_texels(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        a: AOperand<'_>,
        rows: usize,
        out: &TexelRows,
        relu_a: bool,
    ) {
        assert!(!self.variant.tiled, "texel output needs a register tile");
        assert!(self.n.is_multiple_of(4), "texel output needs n % 4 == 0");
        assert!(
            rows * self.n / 4 <= out.capacity(),
            "out exceeds its texels"
        );
        if rows == 0 {
            return;
        }
        let (a_stride, a_offset) = a.stride_offset();
        let a_end = (rows - 1) * a_stride as usize + a_offset as usize + self.k;
        let (pipeline, a) = self.a_pipeline(gpu, &a, a_end, true);
        let tile_cols = 4 * self.variant.tnv as usize;
        let col_tiles = self.n.div_ceil(tile_cols) as u32;
        let params = Params {
            m: rows as u32,
            k: self.k as u32,
            n: self.n as u32,
            nv4: self.nv4 as u32,
            a_stride,
            a_offset,
            a_row0: 0,
            out_stride: self.n as u32,
            out_offset: 0,
            out_row0: 0,
            res_stride: 0,
            res_offset: 0,
            flags: relu_a as u32,
            col_tiles,
            relu_floor: if relu_a { 0.0 } else { f32::MIN },
            _pad: 0,
        };
        let slot = 0;
        while self.slots.len() <= slot {
            self.slots.push(ParamSlot::new(gpu, "gemm.params", params));
        }
        let b = self.b.binding();
        let s = &mut self.slots[slot];
        s.set(gpu, params);
        let bind = s.bind(
            gpu,
            &pipeline,
            &[
                a,
                b,
                self.bias.binding(),
                wgpu::BindingResource::TextureView(out.view()),
            ],
        );
        Self::dispatch(self.variant.tm, pass, &pipeline, bind, rows, col_tiles);
    }
}
