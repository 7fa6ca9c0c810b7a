//! How the adapter pays for reads from a small table (64 KiB, the default uniform-binding
//! limit) through a storage buffer, a sampled texture, a read-only storage texture and a
//! uniform buffer, in the two patterns of a GEMM's operands: every lane reading the same
//! row (a lane-uniform loop index: the weights), and lanes reading different rows (a
//! gather: the columns).
//! `cargo run --release -p lf-gpu --example uniform_paths`
//!
//! A probe of the machine, like `load_paths`. Mesa 22.3's lavapipe loads a storage buffer
//! lane by lane behind a branch per lane, gathers a uniform buffer with straight-line
//! loads, and loads it once and broadcasts where the offset is a compile-time uniform
//! (`nir_src_is_always_uniform`: constants, not loop counters). Within a pattern all
//! variants add the same rows in the same order and must agree bit for bit.

use std::time::Instant;

use lf_gpu::{AdapterChoice, Gpu, Shader, TexelRows, wgpu};

const TABLE: u32 = 4096; // rows of vec4<f32>: 64 KiB
const QUERIES: u32 = 8192;
const PER: u32 = 64; // rows summed per invocation

const SHADER: &str = r#"
@group(0) @binding(0) var<storage, read> rows: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> index: array<u32>;
@group(0) @binding(2) var<storage, read_write> out: array<vec4<f32>>;
@group(0) @binding(3) var rows_tex: texture_2d<f32>;
@group(0) @binding(4) var<uniform> urows: array<vec4<f32>, 4096>;
@group(0) @binding(5) var rows_img: texture_storage_2d<rgba32float, read>;
const PER: u32 = 64u;

fn texel(t: u32) -> vec2<u32> { return vec2<u32>(t & 1023u, t >> 10u); }
// The lane-uniform pattern: row k of a fixed stride walk, the same in every lane.
fn walk(k: u32) -> u32 { return (k * 37u) & 4095u; }

@compute @workgroup_size(64)
fn storage_same(@builtin(global_invocation_id) gid: vec3<u32>) {
    var s = vec4<f32>(0.0);
    for (var k = 0u; k < PER; k++) { s += rows[walk(k)]; }
    out[gid.x] = s;
}
@compute @workgroup_size(64)
fn texture_same(@builtin(global_invocation_id) gid: vec3<u32>) {
    var s = vec4<f32>(0.0);
    for (var k = 0u; k < PER; k++) { s += textureLoad(rows_tex, texel(walk(k)), 0); }
    out[gid.x] = s;
}
@compute @workgroup_size(64)
fn image_same(@builtin(global_invocation_id) gid: vec3<u32>) {
    var s = vec4<f32>(0.0);
    for (var k = 0u; k < PER; k++) { s += textureLoad(rows_img, texel(walk(k))); }
    out[gid.x] = s;
}
@compute @workgroup_size(64)
fn image_gather(@builtin(global_invocation_id) gid: vec3<u32>) {
    var s = vec4<f32>(0.0);
    for (var k = gid.x * PER; k < (gid.x + 1u) * PER; k++) {
        s += textureLoad(rows_img, texel(index[k]));
    }
    out[gid.x] = s;
}
@compute @workgroup_size(64)
fn uniform_same(@builtin(global_invocation_id) gid: vec3<u32>) {
    var s = vec4<f32>(0.0);
    for (var k = 0u; k < PER; k++) { s += urows[walk(k)]; }
    out[gid.x] = s;
}
@compute @workgroup_size(64)
fn storage_gather(@builtin(global_invocation_id) gid: vec3<u32>) {
    var s = vec4<f32>(0.0);
    for (var k = gid.x * PER; k < (gid.x + 1u) * PER; k++) { s += rows[index[k]]; }
    out[gid.x] = s;
}
@compute @workgroup_size(64)
fn texture_gather(@builtin(global_invocation_id) gid: vec3<u32>) {
    var s = vec4<f32>(0.0);
    for (var k = gid.x * PER; k < (gid.x + 1u) * PER; k++) {
        s += textureLoad(rows_tex, texel(index[k]), 0);
    }
    out[gid.x] = s;
}
@compute @workgroup_size(64)
fn uniform_gather(@builtin(global_invocation_id) gid: vec3<u32>) {
    var s = vec4<f32>(0.0);
    for (var k = gid.x * PER; k < (gid.x + 1u) * PER; k++) { s += urows[index[k]]; }
    out[gid.x] = s;
}
// The lane-uniform walk with constant offsets (unrolled by the host), the one form
// Mesa 22.3 recognises as uniform.
@compute @workgroup_size(64)
fn uniform_const(@builtin(global_invocation_id) gid: vec3<u32>) {
    var s = vec4<f32>(0.0);
{{UNROLLED}}
    out[gid.x] = s;
}
"#;

fn unrolled() -> String {
    (0..PER)
        .map(|k| format!("    s += urows[{}u];\n", (k * 37) & (TABLE - 1)))
        .collect()
}

fn main() {
    let gpu = Gpu::new(&AdapterChoice::resolve(None)).expect("no adapter");
    println!("adapter: {}", gpu.describe());
    println!(
        "max uniform binding: {} bytes",
        gpu.device.limits().max_uniform_buffer_binding_size
    );
    let rows: Vec<[f32; 4]> = (0..TABLE)
        .map(|i| [i as f32, 1.0, (i % 7) as f32, 0.5])
        .collect();
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let index: Vec<u32> = (0..QUERIES * PER)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state % TABLE as u64) as u32
        })
        .collect();
    let rows_buf = gpu.upload("rows", &rows);
    let index_buf = gpu.upload("index", &index);
    let out = gpu.zeros::<[f32; 4]>("out", QUERIES as usize);
    // Bound both as a sampled texture and as a read-only storage texture.
    let rows_tex = TexelRows::new(&gpu, "rows", rows.len());
    rows_tex.write(&gpu, bytemuck::cast_slice(&rows));
    let urows = gpu.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("urows"),
        size: (TABLE * 16) as u64,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    gpu.queue
        .write_buffer(&urows, 0, bytemuck::cast_slice(&rows));
    let shader = Shader {
        name: "uniform_paths",
        source: SHADER,
    }
    .variant()
    .set("UNROLLED", unrolled());
    for (pattern, entries) in [
        (
            "same row in every lane",
            &[
                ("storage_same", "storage", &[0u32, 2][..]),
                ("texture_same", "texture", &[2, 3]),
                ("image_same", "read-only storage texture", &[2, 5]),
                ("uniform_same", "uniform, loop index", &[2, 4]),
                ("uniform_const", "uniform, constant offsets", &[2, 4]),
            ][..],
        ),
        (
            "a different row in each lane",
            &[
                ("storage_gather", "storage", &[0, 1, 2][..]),
                ("texture_gather", "texture", &[1, 2, 3]),
                ("image_gather", "read-only storage texture", &[1, 2, 5]),
                ("uniform_gather", "uniform", &[1, 2, 4]),
            ],
        ),
    ] {
        println!("{pattern}:");
        let mut reference: Option<Vec<[f32; 4]>> = None;
        for &(entry, what, bindings) in entries {
            let pipe = gpu.pipeline(&shader, entry);
            let entries: Vec<wgpu::BindGroupEntry> = bindings
                .iter()
                .map(|&b| wgpu::BindGroupEntry {
                    binding: b,
                    resource: match b {
                        0 => rows_buf.binding(),
                        1 => index_buf.binding(),
                        2 => out.binding(),
                        3 | 5 => wgpu::BindingResource::TextureView(rows_tex.view()),
                        _ => urows.as_entire_binding(),
                    },
                })
                .collect();
            let bind = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: None,
                layout: &pipe.get_bind_group_layout(0),
                entries: &entries,
            });
            let run = || {
                let mut enc = gpu.encoder();
                {
                    let mut pass = enc.begin_compute_pass(&Default::default());
                    pass.set_pipeline(&pipe);
                    pass.set_bind_group(0, &bind, &[]);
                    pass.dispatch_workgroups(QUERIES / 64, 1, 1);
                }
                gpu.submit(enc);
                gpu.wait();
            };
            run();
            let got = gpu.read(&out);
            match &reference {
                None => reference = Some(got),
                Some(r) => assert!(
                    bytemuck::cast_slice::<_, u32>(r) == bytemuck::cast_slice::<_, u32>(&got),
                    "{entry} differs from the storage-buffer sums"
                ),
            }
            let mut best = f64::INFINITY;
            for _ in 0..5 {
                let t = Instant::now();
                run();
                best = best.min(t.elapsed().as_secs_f64());
            }
            let ns = best * 1e9 / (QUERIES * PER) as f64;
            println!(
                "  {what}: {:.2} ms, {ns:.2} ns per row and invocation",
                best * 1e3
            );
        }
    }
}
