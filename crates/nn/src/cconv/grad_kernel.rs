//! Host side of `shaders/cconv_backward_kernel.wgsl`: the kernel gradient
//! `grad_kernel[t,o] = Σ_i Col_i[t]·G'_i[o]` as a barrier-free register-tiled product,
//! one dispatch per column chunk, each entry one sequential sum in ascending i (the
//! order of [`super::cconv_grad_kernel_cpu`]), continued across chunks.

use bytemuck::{Pod, Zeroable};
use lf_gpu::{Gpu, GpuBuf, ParamSlot, Shader, TexelRows, Variant, wgpu};

const TEMPLATE: Shader = lf_gpu::shader!("cconv_backward_kernel");

/// Register tile of one invocation: `tm` kernel rows (`t = base + lane + 64·r`; with
/// texel columns, `tm` a multiple of 4, `t = base + 4·(lane + 64·q) + e` for `r = 4q + e`)
/// × `4·tnv` output channels, the row loop unrolled `unroll` times (1, 2, 4 or 8).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct KernelGradTile {
    pub tm: u32,
    pub tnv: u32,
    pub unroll: u32,
    /// Share G's loads across subgroups of this many lanes (0: each lane loads its own;
    /// needs [`Gpu::subgroup_size`] to be exactly this), as the forward GEMM shares B's.
    pub subgroup: u32,
}

impl KernelGradTile {
    /// The tile for an adapter and `C_out`: on software adapters up to 32 channels, the
    /// row loop unrolled 4×, and with a fixed subgroup size 4 kernel rows sharing G's
    /// loads across the subgroup, else 8 rows. Shared loads, conv1's shape, the tiles in
    /// turn on a 2-core AMD EPYC host (2026-12-18): 4×32 shared 142–178 ms a chunk,
    /// 4×32 unrolled 8× shared 164–228, 4×32 own loads 206–215, 8×32 own 217–276.
    /// (`cargo test -p lf-nn --release --test bench_conv1 -- --ignored --nocapture`,
    /// `LF_KGRAD_TILE="tm,tnv,unroll,subgroup;..."` times tiles round robin.) Before
    /// sharing, on a shared, loaded 2-core machine: 8×32 beat 4×32, 8×16, 16×16 and 8×64; unrolling 4× gained 1.0–1.45× over
    /// none. All of them are 12–20× faster than one invocation per entry, at half to two
    /// thirds of the forward GEMM's throughput. Real GPUs get a small tile (more
    /// invocations; lanes read consecutive column entries); untimed on one.
    pub fn for_gpu(gpu: &Gpu, cout: usize) -> Self {
        Self::for_adapter(gpu.is_software(), gpu.subgroup_size(), cout)
    }

    fn for_adapter(software: bool, subgroup: Option<u32>, cout: usize) -> Self {
        let tnv = cout.div_ceil(4).clamp(1, 8) as u32;
        if software {
            let subgroup = subgroup.unwrap_or(0);
            KernelGradTile {
                tm: if subgroup > 0 { 4 } else { 8 },
                tnv,
                unroll: 4,
                subgroup,
            }
        } else {
            KernelGradTile {
                tm: 1,
                tnv: tnv.min(2),
                unroll: 1,
                subgroup: 0,
            }
        }
    }

    /// The WGSL of this tile: the template's constants replaced, its accumulation
    /// unrolled into named registers (lavapipe spills indexed arrays), with `g_vec4` G'
    /// read as texels and with `col_texels` the columns.
    pub fn shader(self, g_vec4: bool, col_texels: bool) -> Variant {
        assert!(self.tm >= 1 && self.tnv >= 1 && [1, 2, 4, 8].contains(&self.unroll));
        assert!(
            !col_texels || self.tm.is_multiple_of(4),
            "texel columns take 4 rows a fetch"
        );
        TEMPLATE
            .variant()
            .set("TM", self.tm)
            .set("TNV", self.tnv)
            .define("G_VEC4", g_vec4)
            .define("COL_TEXELS", col_texels)
            .define("SUBGROUP", self.subgroup > 0)
            .set("ACC", self.unrolled(col_texels))
    }

    /// Every shader [`KernelGradTile::for_gpu`]'s tiles can request: any adapter kind,
    /// every subgroup size [`Gpu::subgroup_size`] returns, every `C_out`.
    #[cfg(test)]
    pub(crate) fn shader_variants() -> Vec<Variant> {
        let mut out = Vec::new();
        for (software, sg) in [(false, None), (true, None)]
            .into_iter()
            .chain((0..=6).map(|i| (true, Some(1 << i))))
        {
            for tnv in 1..=if software { 8 } else { 2 } {
                let tile = Self::for_adapter(software, sg, 4 * tnv);
                for (g_vec4, col_texels) in
                    [(false, false), (true, false), (false, true), (true, true)]
                {
                    if !col_texels || tile.tm.is_multiple_of(4) {
                        out.push(tile.shader(g_vec4, col_texels));
                    }
                }
            }
        }
        out
    }

    /// `cconv_backward_kernel.wgsl`'s `{{ACC}}`, every tile index in a named variable: the same
    /// products and the same ascending-i chain per entry, so the same bits.
    fn unrolled(self, col_texels: bool) -> String {
        use std::fmt::Write;
        let (rows, cols) = (0..self.tm, 0..self.tnv);
        let quads = 0..self.tm / 4;
        let mut s = String::new();
        s.push_str("    let cl = P.cout - 1u;\n");
        if col_texels {
            // The workgroup's 64·TM rows as 16·TM texels; lane takes texels lane + 64·q.
            s.push_str(
                "    let t4b = (t_base - lane) / 4u + lane;\n    let lq = P.col_len / 4u - 1u;\n",
            );
            for q in quads.clone() {
                let _ = writeln!(s, "    let tq{q} = min(t4b + {q}u * 64u, lq);");
            }
        }
        for r in rows.clone() {
            if col_texels {
                let _ = writeln!(
                    s,
                    "    tt[{r}] = (t4b + {}u * 64u) * 4u + {}u;",
                    r / 4,
                    r % 4
                );
            } else {
                let _ = writeln!(s, "    tt[{r}] = t_base + {r}u * 64u;");
            }
            let _ = writeln!(s, "    let tc{r} = min(tt[{r}], P.col_len - 1u);");
            for v in cols.clone() {
                let _ = writeln!(s, "    var acc{r}_{v} = vec4<f32>(0.0);");
            }
        }
        s.push_str("    if (P.first == 0u) {\n");
        for v in cols.clone() {
            let _ = writeln!(s, "        let o{v} = (vb + {v}u) * 4u;");
        }
        for r in rows.clone() {
            let _ = writeln!(s, "        let kb{r} = tc{r} * P.cout;");
            for v in cols.clone() {
                let _ = writeln!(
                    s,
                    "        acc{r}_{v} = vec4<f32>(grad_kernel[kb{r} + min(o{v}, cl)], \
                     grad_kernel[kb{r} + min(o{v} + 1u, cl)], grad_kernel[kb{r} + min(o{v} + 2u, cl)], \
                     grad_kernel[kb{r} + min(o{v} + 3u, cl)]);"
                );
            }
        }
        s.push_str("    }\n    var i = 0u;\n");
        // With `subgroup` lanes sharing G's loads: the block's `steps·tnv` vec4s
        // (`q = u·tnv + v`), lane `l` fetching `l, l + sg, ..` (past the end: the last
        // again), each handed to every lane by `subgroupBroadcast`.
        let sg = self.subgroup;
        let tnv = self.tnv;
        let shared_loads = |s: &mut String, steps: u32| {
            let block = steps * tnv;
            for h in 0..block.div_ceil(sg) {
                let _ = writeln!(
                    s,
                    "        let q{h} = min(sgl + {}u, {}u);\n        let sg{h} = load_g(P.row0 + i + q{h} / {tnv}u, vb + q{h} % {tnv}u);",
                    sg * h,
                    block - 1
                );
            }
        };
        let step = |s: &mut String, u: u32| {
            let _ = writeln!(s, "        let cb{u} = (i + {u}u) * P.col_len;");
            for v in cols.clone() {
                let q = u * tnv + v;
                if let Some(h) = q.checked_div(sg) {
                    let _ = writeln!(
                        s,
                        "        let g{u}_{v} = subgroupBroadcast(sg{h}, {}u);",
                        q % sg
                    );
                } else {
                    let _ = writeln!(
                        s,
                        "        let g{u}_{v} = load_g(P.row0 + i + {u}u, vb + {v}u);"
                    );
                }
            }
            if col_texels {
                for q in quads.clone() {
                    let _ = writeln!(
                        s,
                        "        let x{u}_{q} = cb{u} / 4u + tq{q};\n        let cv{u}_{q} = textureLoad(col_tex, vec2<u32>(x{u}_{q} & 1023u, x{u}_{q} >> 10u));"
                    );
                }
            }
            for r in rows.clone() {
                if col_texels {
                    let c = ["x", "y", "z", "w"][r as usize % 4];
                    let _ = writeln!(s, "        let c{u}_{r} = cv{u}_{}.{c};", r / 4);
                } else {
                    let _ = writeln!(s, "        let c{u}_{r} = columns[cb{u} + tc{r}];");
                }
                for v in cols.clone() {
                    let _ = writeln!(s, "        acc{r}_{v} = acc{r}_{v} + c{u}_{r} * g{u}_{v};");
                }
            }
        };
        if self.unroll > 1 {
            let _ = writeln!(
                s,
                "    let ru = P.rows - P.rows % {}u;\n    for (; i < ru; i += {}u) {{",
                self.unroll, self.unroll
            );
            if sg > 0 {
                shared_loads(&mut s, self.unroll);
            }
            for u in 0..self.unroll {
                step(&mut s, u);
            }
            s.push_str("    }\n");
        }
        s.push_str("    for (; i < P.rows; i++) {\n");
        if sg > 0 {
            shared_loads(&mut s, 1);
        }
        step(&mut s, 0);
        s.push_str("    }\n    var acc: array<vec4<f32>, TM * TNV>;\n");
        for r in rows {
            for v in cols.clone() {
                let _ = writeln!(s, "    acc[{}] = acc{r}_{v};", r * self.tnv + v);
            }
        }
        s
    }
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
struct Params {
    row0: u32,
    rows: u32,
    col_len: u32,
    cout: u32,
    first: u32,
    col_tiles: u32,
    gv4: u32,
    _pad: u32,
}

/// One chunk's operands: `columns [rows, L]` (chunk-local rows), `G' [N_out, C_out]`
/// (global rows `row0..row0 + rows`), the running sums `grad_kernel [L, C_out]`.
pub struct KernelGradChunk<'a> {
    pub columns: ColumnsRef<'a>,
    pub g_scaled: &'a GpuBuf<f32>,
    /// G' as texels (every row, packed in this submission before the chunk), read instead
    /// of `g_scaled` when C_out % 4 == 0; `None` reads `g_scaled` (scalar loads).
    pub g_texels: Option<&'a TexelRows>,
    pub grad_kernel: &'a GpuBuf<f32>,
    pub row0: usize,
    pub rows: usize,
    /// The first chunk: the sums start from 0.
    pub first: bool,
}

/// Where a chunk's columns are: floats `[rows, L]` in a buffer, or the same floats as
/// texels (`L % 4 == 0`, and a tile of a multiple of 4 rows).
#[derive(Clone, Copy)]
pub enum ColumnsRef<'a> {
    Buffer(&'a GpuBuf<f32>),
    Texels(&'a TexelRows),
}

/// The kernel-gradient stage: its tile and one parameter slot per chunk (the pipelines,
/// one per kind of G' and column loads, come from the device's cache).
pub struct KernelGrad {
    col_len: usize,
    cout: usize,
    tile: KernelGradTile,
    slots: Vec<ParamSlot<Params>>,
}

impl KernelGrad {
    pub fn new(gpu: &Gpu, col_len: usize, cout: usize, tile: KernelGradTile) -> Self {
        assert!(
            tile.subgroup == 0 || gpu.subgroup_size() == Some(tile.subgroup),
            "{tile:?}: shared G' loads need the device's fixed subgroup size ({:?})",
            gpu.subgroup_size()
        );
        // Compiled here, not at the first record: the storage-column pipelines.
        for g_vec4 in [false, true] {
            gpu.pipeline(&tile.shader(g_vec4, false), "main");
        }
        Self {
            col_len,
            cout,
            tile,
            slots: Vec::new(),
        }
    }

    pub fn tile(&self) -> KernelGradTile {
        self.tile
    }

    /// Records chunk `slot` (one slot per chunk and submission).
    pub fn record(
        &mut self,
        gpu: &Gpu,
        pass: &mut wgpu::ComputePass<'_>,
        slot: usize,
        c: &KernelGradChunk<'_>,
    ) {
        let (l, cout, t) = (self.col_len, self.cout, self.tile);
        if c.rows == 0 || l == 0 || cout == 0 {
            return;
        }
        let col_texels = match c.columns {
            ColumnsRef::Buffer(b) => {
                assert!(b.len >= c.rows * l, "columns hold the chunk");
                false
            }
            ColumnsRef::Texels(t) => {
                assert!(
                    l.is_multiple_of(4) && t.capacity() * 4 >= c.rows * l,
                    "column texels hold the chunk"
                );
                true
            }
        };
        assert!(c.g_scaled.len >= (c.row0 + c.rows) * cout);
        assert!(c.grad_kernel.len >= l * cout);
        let g_texels = c.g_texels.filter(|_| cout.is_multiple_of(4));
        let g_vec4 = g_texels.is_some();
        if let Some(t) = g_texels {
            assert!(
                t.capacity() * 4 >= (c.row0 + c.rows) * cout,
                "G' texels hold the chunk"
            );
        }
        let col_tiles = cout.div_ceil(4 * t.tnv as usize) as u32;
        let params = Params {
            row0: c.row0 as u32,
            rows: c.rows as u32,
            col_len: l as u32,
            cout: cout as u32,
            first: c.first as u32,
            col_tiles,
            gv4: (cout / 4) as u32,
            _pad: 0,
        };
        while self.slots.len() <= slot {
            self.slots
                .push(ParamSlot::new(gpu, "cconv.bwd.kernel", params));
        }
        let pipeline = &gpu.pipeline(&t.shader(g_vec4, col_texels), "main");
        let g = match g_texels {
            Some(t) => wgpu::BindingResource::TextureView(t.view()),
            None => c.g_scaled.binding(),
        };
        let s = &mut self.slots[slot];
        s.set(gpu, params);
        let bind = s.bind(
            gpu,
            pipeline,
            &[
                match c.columns {
                    ColumnsRef::Buffer(b) => b.binding(),
                    ColumnsRef::Texels(t) => wgpu::BindingResource::TextureView(t.view()),
                },
                g,
                c.grad_kernel.binding(),
            ],
        );
        let groups = col_tiles * l.div_ceil(64 * t.tm as usize) as u32;
        let (x, y) = if groups <= 65535 {
            (groups, 1)
        } else {
            (65535, groups.div_ceil(65535))
        };
        pass.set_pipeline(pipeline);
        pass.set_bind_group(0, bind, &[]);
        pass.dispatch_workgroups(x, y, 1);
    }
}
