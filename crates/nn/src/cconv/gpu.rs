//! GPU CConv layer: `shaders/cconv_columns.wgsl` fills the columns of a chunk of output
//! points, then the shared GEMM (`shaders/gemm.wgsl`) multiplies them with the kernel
//! `[L, C_out]` and adds the bias. Chunking over output points bounds the columns
//! scratch (N_out × L floats is 197 MB for the paper's conv1) and has no numeric effect.

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, ParamSlot, Shader, TexelRows, Variant, dispatch, wgpu};

use super::CConvOptions;
use super::geometry::{CConvGeometry, GeometryInputs};
use super::transform::{Transform, chunk_channels};
use crate::MatView;
use crate::gemm::{AOperand, Gemm, GemmEpilogue, GemmVariant, Rows};

const COLUMNS: Shader = lf_gpu::shader!("cconv_columns");

/// Upper bound for one chunk's columns buffer, so memory stays bounded on any adapter.
pub const COLUMNS_CAP_BYTES: u64 = 64 << 20;

/// Channels per column-fill invocation for `o`: 8 where the private-column variant fits
/// two vec4 groups, else 4.
pub(crate) fn fill_channels(o: &CConvOptions) -> usize {
    if private_columns(o) && o.in_channels.is_multiple_of(8) {
        8
    } else {
        4
    }
}

/// The private-column fill applies: C_in % 4 == 0 and a kernel of at most 64 cells.
fn private_columns(o: &CConvOptions) -> bool {
    o.in_channels.is_multiple_of(4) && o.cells() <= 64
}

/// `cconv_columns.wgsl`'s `{{COL}}`: column access of the private-column variants, `w` vec4 groups (4·w channels) per
/// invocation: the invocation sums its slice of the column in private memory (one vec4
/// per cell and group, the same per-channel arithmetic and order as the scalar template)
/// and writes it out once. On lavapipe the scattered storage read-modify-writes of the
/// scalar template measured about 2× slower than one group, and two groups take another
/// 8–9 % off conv1 (535 against 588 ms, `bench_conv1`): the neighbour's geometry and
/// weights are shared by twice the channels. Four groups were slower again (615 ms).
/// With `texels`, `feat_load` reads each group as one texel of `feat_tex`; with
/// `col_texels`, `col_finish` stores the column as texels of a storage texture (texel
/// `i` holding floats `4i..4i + 4`), which the GEMM reads ([`crate::gemm::ALoad::Texels`]).
fn private_columns_block(w: usize, texels: bool, col_texels: bool) -> String {
    use std::fmt::Write;
    let mut s = String::from(if col_texels {
        "@group(0) @binding(5) var columns_tex: texture_storage_2d<rgba32float, write>;\n"
    } else {
        "@group(0) @binding(5) var<storage, read_write> columns: array<vec4<f32>>;\n"
    });
    for q in 0..w {
        let _ = writeln!(
            s,
            "var<private> col{q}: array<vec4<f32>, 64>;\nvar<private> f{q}: vec4<f32>;"
        );
    }
    s.push_str("fn feat_load(fb: u32, nc: u32, relu: bool, imp: f32) {\n");
    if texels {
        // The same per-channel max and product as the scalar loads, on vec4 texels.
        for q in 0..w {
            let _ = writeln!(
                s,
                "    let t{q} = (fb >> 2u) + {q}u;\n    var v{q} = textureLoad(feat_tex, vec2<u32>(t{q} & 1023u, t{q} >> 10u));\n    if (relu) {{ v{q} = max(v{q}, vec4<f32>(0.0)); }}\n    f{q} = v{q} * imp;"
            );
        }
        s.push_str("}\n");
    } else {
        s.push_str("    for (var e = 0u; e < 4u; e++) {\n");
        for q in 0..w {
            let _ = writeln!(
                s,
                "        var v{q} = inp_feat[fb + {}u + e];\n        if (relu) {{ v{q} = max(v{q}, 0.0); }}\n        f{q}[e] = v{q} * imp;",
                4 * q
            );
        }
        s.push_str("    }\n}\n");
    }
    s.push_str("fn col_init(cbase: u32, cin: u32, nc: u32, kk: u32) {\n    for (var s = 0u; s < kk; s++) {\n");
    for q in 0..w {
        let _ = writeln!(s, "        col{q}[s] = vec4<f32>(0.0);");
    }
    s.push_str("    }\n}\nfn col_add(cbase: u32, s: u32, cin: u32, nc: u32, w: f32) {\n");
    for q in 0..w {
        let _ = writeln!(s, "    col{q}[s] = col{q}[s] + w * f{q};");
    }
    s.push_str("}\nfn col_finish(cbase: u32, cin: u32, nc: u32, kk: u32) {\n    for (var s = 0u; s < kk; s++) {\n");
    for q in 0..w {
        if col_texels {
            let _ = writeln!(
                s,
                "        let v{q} = (cbase + s * cin + {}u) >> 2u;\n        textureStore(columns_tex, vec2<u32>(v{q} & 1023u, v{q} >> 10u), col{q}[s]);",
                4 * q
            );
        } else {
            let _ = writeln!(
                s,
                "        columns[(cbase + s * cin + {}u) >> 2u] = col{q}[s];",
                4 * q
            );
        }
    }
    s.push_str("    }\n}\n");
    s
}

/// Which of a fill's operands are texels of a [`TexelRows`] instead of storage buffers
/// (private-column variants only): the features (binding 2) and the geometry (binding 1),
/// read as read-only storage textures, and the columns it writes (binding 5, a write-only
/// one). The sums are the same whichever.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub(crate) struct FillVariant {
    pub feat_texels: bool,
    pub geom_texels: bool,
    pub col_texels: bool,
}

/// The column-fill shader for `o`: the scalar template, or a private-column variant of
/// [`fill_channels`] channels reading and writing as `v` says.
pub(crate) fn columns_shader(o: &CConvOptions, v: FillVariant) -> Variant {
    let private = private_columns(o);
    assert!(
        private || v == FillVariant::default(),
        "only the private-column fills read or write texels"
    );
    let gw = fill_channels(o);
    let shader = COLUMNS
        .variant()
        .set("GW", gw)
        .define("PRIVATE", private)
        .define("FEAT_TEXELS", v.feat_texels)
        .define("GEOM_TEXELS", v.geom_texels);
    if private {
        shader.set(
            "COL",
            private_columns_block(gw / 4, v.feat_texels, v.col_texels),
        )
    } else {
        shader
    }
}

/// Every fill shader [`columns_shader`] can compose: the scalar one, and each private
/// one of 4 and 8 channels with each of its operands as texels or not.
#[cfg(test)]
pub(crate) fn columns_variants() -> Vec<Variant> {
    let mut out = vec![columns_shader(
        &CConvOptions::dlf(3, 1),
        FillVariant::default(),
    )];
    for cin in [4, 8] {
        for bits in 0..8 {
            let v = FillVariant {
                feat_texels: bits & 1 != 0,
                geom_texels: bits & 2 != 0,
                col_texels: bits & 4 != 0,
            };
            out.push(columns_shader(&CConvOptions::dlf(cin, 1), v));
        }
    }
    out
}

/// The fill pipeline of `o` for `v`, from the device's cache.
pub(crate) fn fill_pipeline(gpu: &Gpu, o: &CConvOptions, v: FillVariant) -> wgpu::ComputePipeline {
    gpu.pipeline(&columns_shader(o, v), "main")
}

/// The geometry as the fill of `o` reads it: its texels where they exist and the fill
/// is a private-column variant, else its buffer; and whether it is texels.
pub(crate) fn geometry_binding<'a>(
    o: &CConvOptions,
    geom: &'a GpuBuf<[f32; 4]>,
    texels: Option<&'a TexelRows>,
) -> (wgpu::BindingResource<'a>, bool) {
    match texels.filter(|_| private_columns(o)) {
        Some(t) => (wgpu::BindingResource::TextureView(t.view()), true),
        None => (geom.binding(), false),
    }
}

/// The features can be read as vec4 texels: a private-column fill, 4-aligned rows and a
/// buffer within the device's texture size.
pub(crate) fn texel_features(gpu: &Gpu, o: &CConvOptions, fv: &MatView<'_>) -> bool {
    private_columns(o)
        && TexelRows::fits(gpu, fv.buf.len / 4)
        && fv.stride.is_multiple_of(4)
        && fv.offset.is_multiple_of(4)
        && fv.buf.len.is_multiple_of(4)
}

/// The GPU buffers one CConv call reads. Positions are `[x, y, z, unused]` rows; the
/// neighbour lists are CSR: `row_splits [n_out + 1]` (exclusive prefix, last = total) and
/// `index [total]` into the input points, for output point i in `row_splits[i]..row_splits[i+1]`.
pub struct CConvInputs<'a> {
    pub inp_positions: &'a GpuBuf<[f32; 4]>,
    /// `[N_in, C_in]` features, possibly a channel slice of a wider buffer.
    pub inp_features: MatView<'a>,
    pub out_positions: &'a GpuBuf<[f32; 4]>,
    pub n_out: usize,
    pub row_splits: &'a GpuBuf<u32>,
    pub index: &'a GpuBuf<u32>,
    /// The lists' geometry under this layer's options, already recorded in this
    /// submission (shared by layers over the same lists); `None`: the layer computes it.
    pub geometry: Option<&'a CConvGeometry>,
}

/// `cconv_columns.wgsl`'s parameters (also used by the backward's column fill).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
pub(crate) struct FillParams {
    pub row0: u32,
    pub rows: u32,
    pub cin: u32,
    pub n_groups: u32,
    pub feat_stride: u32,
    pub feat_offset: u32,
    pub col_len: u32,
    pub kw: u32,
    pub kh: u32,
    pub kd: u32,
    pub interp: u32,
    pub flags: u32,
    pub _pad: [u32; 2],
}

impl FillParams {
    /// The fill of output rows `row0..row0 + rows` of `opts` from features `fv`.
    pub(crate) fn for_chunk(
        opts: &CConvOptions,
        fv: &MatView<'_>,
        row0: usize,
        rows: usize,
        flags: u32,
    ) -> Self {
        let [kd, kh, kw] = opts.kernel_size.map(|k| k as u32);
        let cin = opts.in_channels;
        FillParams {
            row0: row0 as u32,
            rows: rows as u32,
            cin: cin as u32,
            n_groups: cin.div_ceil(fill_channels(opts)) as u32,
            feat_stride: fv.stride,
            feat_offset: fv.offset,
            col_len: opts.column_len() as u32,
            kw,
            kh,
            kd,
            interp: opts.interpolation.code(),
            flags,
            _pad: [0; 2],
        }
    }
}

/// One continuous-convolution layer with its kernel and bias resident on the GPU and
/// its scratch (columns, ψ, uniforms, bind groups) reused across calls.
pub struct CConvLayer {
    pub opts: CConvOptions,
    gemm: Gemm,
    /// The features' texel copy ([`texel_features`]).
    feat_texels: TexelRows,
    chunk_rows: usize,
    /// The columns of one chunk: texels where the fill is a private-column variant and
    /// the GEMM a register kernel (the A loads of lavapipe's GEMM), else a buffer.
    columns: Columns,
    psi: Option<GpuBuf<f32>>,
    slots: Vec<ParamSlot<FillParams>>,
    /// Own geometry for calls that bring none.
    geometry: Option<CConvGeometry>,
    /// The transform-then-gather path, for layers whose C_out is small against C_in.
    transform: Option<Transform>,
    path: ConvPath,
    /// Whether the last [`CConvLayer::record`] took the transform path (its CPU twin
    /// follows the same order).
    took_transform: bool,
}

/// A chunk's columns scratch, written by a fill and read by the GEMM (or the kernel
/// gradient): texels where the fill is a private-column variant and the GEMM a register
/// kernel ([`Columns::texels_apply`]), else a buffer.
pub(crate) enum Columns {
    Buffer(Option<GpuBuf<f32>>),
    Texels(TexelRows),
}

impl Columns {
    pub(crate) fn new(gpu: &Gpu, texels: bool) -> Self {
        if texels {
            Columns::Texels(TexelRows::new(gpu, "cconv.columns", 0))
        } else {
            Columns::Buffer(None)
        }
    }

    /// Whether the columns of `o` (at most `floats` per chunk) can be texels for `gemm`.
    pub(crate) fn texels_apply(
        gpu: &Gpu,
        o: &CConvOptions,
        gemm: GemmVariant,
        floats: usize,
    ) -> bool {
        Self::texels_fit(gpu, o, floats) && !gemm.tiled
    }

    /// Whether a fill of `o` can write them as texels (at most `floats` per chunk).
    pub(crate) fn texels_fit(gpu: &Gpu, o: &CConvOptions, floats: usize) -> bool {
        private_columns(o) && TexelRows::fits(gpu, floats / 4)
    }

    /// The columns as the kernel gradient reads them (after [`Columns::ensure`]).
    pub(crate) fn as_ref(&self) -> crate::ColumnsRef<'_> {
        match self {
            Columns::Buffer(c) => crate::ColumnsRef::Buffer(c.as_ref().expect("columns ensured")),
            Columns::Texels(t) => crate::ColumnsRef::Texels(t),
        }
    }

    pub(crate) fn is_texels(&self) -> bool {
        matches!(self, Columns::Texels(_))
    }

    /// Holds at least `floats` floats (contents dropped when it grows).
    pub(crate) fn ensure(&mut self, gpu: &Gpu, label: &str, floats: usize) {
        match self {
            Columns::Buffer(c) => {
                if c.as_ref().is_none_or(|c| c.len < floats) {
                    *c = Some(gpu.zeros(label, floats.max(1)));
                }
            }
            Columns::Texels(t) => t.ensure(gpu, label, floats.div_ceil(4)),
        }
    }

    /// The fill's binding 5 (after [`Columns::ensure`]).
    pub(crate) fn binding(&self) -> wgpu::BindingResource<'_> {
        match self {
            Columns::Buffer(c) => c.as_ref().expect("columns ensured").binding(),
            Columns::Texels(t) => wgpu::BindingResource::TextureView(t.view()),
        }
    }

    /// The columns as the GEMM's A, rows of `len` floats.
    pub(crate) fn a_operand(&self, len: usize) -> AOperand<'_> {
        match self {
            Columns::Buffer(c) => AOperand::Buffer(MatView {
                buf: c.as_ref().expect("columns ensured"),
                stride: len as u32,
                offset: 0,
            }),
            Columns::Texels(t) => AOperand::Texels {
                texels: t,
                stride: len as u32,
                offset: 0,
            },
        }
    }
}

/// [`ConvPath::Auto`]'s choice of transform-then-gather: inputs no more numerous than
/// the outputs (`G` has a row per input), and less data moved per neighbour. The gather
/// reads `8·C_out` floats per neighbour where the fill adds `8·C_in` twice (read and
/// write); on a software adapter with texel geometry the register GEMM writes `G`'s
/// texels directly, so `C_out ≤ 2·C_in` pays: conv1's layer (96 → 64) took 863–937 ms
/// against 1165–1322 for columns (`bench_conv1`, `LF_CONV_PATH`, alternating, a slow
/// phase of a 2-core AMD EPYC host, 2026-12-18), and the paper's whole step 1923–2036
/// against 2033–2297 ms. Elsewhere `G` goes through a buffer and a copy, which only
/// paid for narrow outputs: the paper's conv3 (64 → 3) went from ~5× to ~1× its GEMM's
/// cost, conv2 (64 → 64) got slower.
fn transform_pays(gpu: &Gpu, o: &CConvOptions, n_in: usize, n_out: usize, texels: bool) -> bool {
    let (cin, cout) = (o.in_channels, o.out_channels);
    n_in <= n_out
        && if gpu.is_software() && texels {
            cout <= 2 * cin
        } else {
            4 * cout.div_ceil(4) <= cin.div_ceil(4)
        }
}

/// Which formulation a layer runs; both compute the op's sum, in different orders.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvPath {
    /// Transform-then-gather where it moves less data ([`transform_pays`]), else columns.
    Auto,
    /// Columns then GEMM, the reference's order (docs/design/cconv.md, "Columns, then GEMM").
    Columns,
    /// Transform then gather (`cconv_gather.wgsl`).
    TransformGather,
}

impl CConvLayer {
    /// `kernel [K_d, K_h, K_w, C_in, C_out]` row-major (read as `[L, C_out]`), `bias [C_out]`.
    pub fn new(gpu: &Gpu, opts: CConvOptions, kernel: &[f32], bias: &[f32]) -> Self {
        let v = GemmVariant::for_gpu_and_width(gpu, opts.out_channels);
        Self::with_gemm_variant(gpu, opts, kernel, bias, v)
    }

    /// As [`CConvLayer::new`] with an explicit GEMM tile (tests and benchmarks).
    pub fn with_gemm_variant(
        gpu: &Gpu,
        opts: CConvOptions,
        kernel: &[f32],
        bias: &[f32],
        variant: GemmVariant,
    ) -> Self {
        let l = opts.column_len();
        assert_eq!(
            kernel.len(),
            l * opts.out_channels,
            "kernel must be [K_d,K_h,K_w,C_in,C_out]"
        );
        let gemm = Gemm::with_variant(gpu, kernel, bias, l, opts.out_channels, variant);
        let cap = gpu.max_binding_bytes().min(COLUMNS_CAP_BYTES);
        let chunk_rows = ((cap / (4 * l as u64)) as usize).max(1);
        let col_texels = Columns::texels_apply(gpu, &opts, variant, chunk_rows * l);
        Self {
            gemm,
            feat_texels: TexelRows::new(gpu, "cconv.feat_texels", 0),
            chunk_rows,
            columns: Columns::new(gpu, col_texels),
            psi: None,
            slots: Vec::new(),
            geometry: None,
            transform: Some(Transform::new(gpu, kernel, bias, variant.tiled)),
            path: ConvPath::Auto,
            took_transform: false,
            opts,
        }
    }

    /// Replaces the kernel and bias in place (an optimiser step).
    pub fn set_weights(&mut self, gpu: &Gpu, kernel: &[f32], bias: &[f32]) {
        self.gemm.set_weights(gpu, kernel, bias);
        if let Some(t) = self.transform.as_mut() {
            t.set_weights(gpu, &self.opts, kernel, bias);
        }
    }

    /// Forces a formulation (tests compare both); the default is [`ConvPath::Auto`].
    pub fn set_path(&mut self, path: ConvPath) {
        self.path = path;
    }

    /// Whether the last recorded forward summed in the transform-then-gather order
    /// ([`crate::cconv_forward_transform_cpu`] is its twin) rather than the columns order.
    pub fn took_transform(&self) -> bool {
        self.took_transform
    }

    /// Writes the columns as texels or to a buffer (tests compare both; the default is
    /// texels where the fill has a private-column variant and the GEMM a register tile).
    pub fn set_columns_as_texels(&mut self, gpu: &Gpu, on: bool) {
        assert!(
            !on || Columns::texels_apply(gpu, &self.opts, self.gemm.variant(), 4),
            "texel columns need a private-column fill and a register GEMM"
        );
        self.columns = Columns::new(gpu, on);
    }

    /// Output points per chunk (tests force small chunks; numerics do not change).
    pub fn set_chunk_rows(&mut self, rows: usize) {
        assert!(rows > 0);
        self.chunk_rows = rows;
    }

    pub fn chunk_rows(&self) -> usize {
        self.chunk_rows
    }

    /// Records the column fill and GEMM of every chunk into `pass`, writing
    /// `out[0..n_out]` (a `[n_out, C_out]` view). `epi.relu_a` applies ReLU to the input
    /// features as the columns are filled; `accumulate` and `residual` act on the output.
    /// Uniforms are written at record time, so record a layer once per submission.
    pub fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        inp: &CConvInputs<'_>,
        out: MatView<'_>,
        epi: &GemmEpilogue<'_>,
    ) {
        let n_out = inp.n_out;
        if n_out == 0 {
            return;
        }
        let o = &self.opts;
        let (cin, l) = (o.in_channels, o.column_len());
        assert!(inp.out_positions.len >= n_out && inp.row_splits.len > n_out);
        let fv = inp.inp_features;
        assert!(fv.offset as usize + cin <= fv.stride as usize || inp.inp_positions.len <= 1);
        assert!(
            inp.inp_positions.len == 0
                || (inp.inp_positions.len - 1) * fv.stride as usize + fv.offset as usize + cin
                    <= fv.buf.len
        );
        let rows_cap = self.chunk_rows.min(n_out);
        if self.columns.is_texels() && !Columns::texels_fit(gpu, o, rows_cap * l) {
            // A chunk set past the device's texture size: its columns go to a buffer.
            self.columns = Columns::new(gpu, false);
        }
        self.columns.ensure(gpu, "cconv.columns", rows_cap * l);
        if self.psi.as_ref().is_none_or(|p| p.len < rows_cap) {
            self.psi = Some(gpu.zeros("cconv.psi", rows_cap));
        }
        let psi = self.psi.as_ref().unwrap();
        let geometry = match inp.geometry {
            Some(g) => g,
            None => {
                let g = self.geometry.get_or_insert_with(|| CConvGeometry::new(gpu));
                let gi = GeometryInputs {
                    inp_positions: inp.inp_positions,
                    out_positions: inp.out_positions,
                    n_out,
                    row_splits: inp.row_splits,
                    index: inp.index,
                };
                g.record(gpu, pass, o, &gi);
                &*g
            }
        };
        let n_in = inp.inp_positions.len;
        let wants_transform = match self.path {
            ConvPath::Columns => false,
            ConvPath::TransformGather => true,
            ConvPath::Auto => transform_pays(gpu, o, n_in, n_out, geometry.texels.is_some()),
        };
        let transform_oc = chunk_channels(gpu, o, n_in).filter(|_| wants_transform);
        self.took_transform = transform_oc.is_some();
        // Feature texels for the fill, and for the transform GEMM where it is a register
        // tile (the tiled kernel reads A from the buffer).
        let texels =
            texel_features(gpu, o, &fv) && !(transform_oc.is_some() && self.gemm.variant().tiled);
        if texels {
            let rows = fv.buf.len / 4;
            self.feat_texels.ensure(gpu, "cconv.feat_texels", rows);
            self.feat_texels.record_pack(gpu, pass, 0, fv.buf, 0, rows);
        }
        if let Some(oc) = transform_oc {
            let t = self
                .transform
                .as_mut()
                .expect("transform path built with the layer");
            let ft = texels.then_some(&self.feat_texels);
            t.record(gpu, pass, o, inp, n_in, oc, geometry, ft, out, epi);
            return;
        }
        let flags = (o.window.is_some() as u32)
            | (o.align_corners as u32) << 1
            | (o.normalize as u32) << 2
            | (epi.relu_a as u32) << 3;
        let gemm_epi = GemmEpilogue {
            relu_a: false,
            ..*epi
        };
        let feat = if texels {
            wgpu::BindingResource::TextureView(self.feat_texels.view())
        } else {
            fv.buf.binding()
        };
        let (geom, geom_texels) = geometry_binding(o, &geometry.geom, geometry.texels.as_ref());
        let fill = &fill_pipeline(
            gpu,
            o,
            FillVariant {
                feat_texels: texels,
                geom_texels,
                col_texels: self.columns.is_texels(),
            },
        );
        for (c, row0) in (0..n_out).step_by(self.chunk_rows).enumerate() {
            let rows = self.chunk_rows.min(n_out - row0);
            let params = FillParams::for_chunk(o, &fv, row0, rows, flags);
            while self.slots.len() <= c {
                self.slots.push(ParamSlot::new(gpu, "cconv.params", params));
            }
            let slot = &mut self.slots[c];
            slot.set(gpu, params);
            let bind = slot.bind(
                gpu,
                fill,
                &[
                    geom.clone(),
                    feat.clone(),
                    inp.row_splits.binding(),
                    inp.index.binding(),
                    self.columns.binding(),
                    psi.binding(),
                ],
            );
            dispatch(pass, fill, bind, rows as u32 * params.n_groups);
            let r = Rows {
                a: self.columns.a_operand(l),
                a_row0: 0,
                out,
                out_row0: row0,
                rows,
                psi: o.normalize.then_some(psi),
            };
            self.gemm.record_rows(gpu, pass, c, &r, &gemm_epi);
        }
    }
}
