//! How the adapter pays for gathered reads: each invocation sums 64 `vec4<f32>` rows picked
//! by an index array (the access pattern of every neighbour loop: CSR index, then the
//! neighbour's row), read through a storage buffer or a sampled texture.
//! `cargo run --release -p lf-gpu --example load_paths`
//!
//! A probe of the machine, not a benchmark of the engine: lavapipe's figures differ several
//! times over between host CPUs, so this says what a given host makes of storage-buffer
//! gathers. All variants add the same rows in the same order and must agree bit for bit.

use std::time::Instant;

use lf_gpu::{AdapterChoice, Gpu, Shader, wgpu};

const ROWS: u32 = 1 << 18; // gathered table: 1024 × 256 texels
const QUERIES: u32 = 8192;
const PER: u32 = 64; // rows summed per invocation

const SHADER: &str = r#"
@group(0) @binding(0) var<storage, read> rows: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> index: array<u32>;
@group(0) @binding(2) var<storage, read_write> out: array<vec4<f32>>;
@group(0) @binding(3) var rows_tex: texture_2d<f32>;
@group(0) @binding(4) var index_tex: texture_2d<u32>;
const PER: u32 = 64u;

fn texel(t: u32) -> vec2<u32> { return vec2<u32>(t & 1023u, t >> 10u); }

@compute @workgroup_size(64)
fn index_only(@builtin(global_invocation_id) gid: vec3<u32>) {
    var s = 0u;
    for (var k = gid.x * PER; k < (gid.x + 1u) * PER; k++) { s += index[k]; }
    out[gid.x] = vec4<f32>(f32(s));
}
@compute @workgroup_size(64)
fn storage_rows(@builtin(global_invocation_id) gid: vec3<u32>) {
    var s = vec4<f32>(0.0);
    for (var k = gid.x * PER; k < (gid.x + 1u) * PER; k++) { s += rows[index[k]]; }
    out[gid.x] = s;
}
@compute @workgroup_size(64)
fn texture_rows(@builtin(global_invocation_id) gid: vec3<u32>) {
    var s = vec4<f32>(0.0);
    for (var k = gid.x * PER; k < (gid.x + 1u) * PER; k++) {
        s += textureLoad(rows_tex, texel(index[k]), 0);
    }
    out[gid.x] = s;
}
@compute @workgroup_size(64)
fn texture_both(@builtin(global_invocation_id) gid: vec3<u32>) {
    var s = vec4<f32>(0.0);
    for (var k = gid.x * PER; k < (gid.x + 1u) * PER; k++) {
        s += textureLoad(rows_tex, texel(textureLoad(index_tex, texel(k), 0).x), 0);
    }
    out[gid.x] = s;
}
"#;

fn texture<T: bytemuck::Pod>(
    gpu: &Gpu,
    format: wgpu::TextureFormat,
    texel_bytes: u32,
    data: &[T],
) -> wgpu::TextureView {
    let bytes: &[u8] = bytemuck::cast_slice(data);
    let height = bytes.len() as u32 / (1024 * texel_bytes);
    let size = wgpu::Extent3d {
        width: 1024,
        height,
        depth_or_array_layers: 1,
    };
    let t = gpu.device.create_texture(&wgpu::TextureDescriptor {
        label: None,
        size,
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    });
    let layout = wgpu::TexelCopyBufferLayout {
        offset: 0,
        bytes_per_row: Some(1024 * texel_bytes),
        rows_per_image: Some(height),
    };
    gpu.queue
        .write_texture(t.as_image_copy(), bytes, layout, size);
    t.create_view(&Default::default())
}

fn main() {
    let gpu = Gpu::new(&AdapterChoice::resolve(None)).expect("no adapter");
    println!("adapter: {}", gpu.describe());
    let rows: Vec<[f32; 4]> = (0..ROWS)
        .map(|i| [i as f32, 1.0, (i % 7) as f32, 0.5])
        .collect();
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let index: Vec<u32> = (0..QUERIES * PER)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state % ROWS as u64) as u32
        })
        .collect();
    let rows_buf = gpu.upload("rows", &rows);
    let index_buf = gpu.upload("index", &index);
    let out = gpu.zeros::<[f32; 4]>("out", QUERIES as usize);
    let rows_tex = texture(&gpu, wgpu::TextureFormat::Rgba32Float, 16, &rows);
    let index_tex = texture(&gpu, wgpu::TextureFormat::R32Uint, 4, &index);
    let shader = Shader {
        name: "load_paths",
        source: SHADER,
    };
    let mut reference: Option<Vec<[f32; 4]>> = None;
    for (entry, what, bindings) in [
        (
            "index_only",
            "index alone (u32, contiguous per invocation)",
            &[1u32, 2][..],
        ),
        (
            "storage_rows",
            "storage index + storage vec4 rows",
            &[0, 1, 2],
        ),
        (
            "texture_rows",
            "storage index + texture vec4 rows",
            &[1, 2, 3],
        ),
        (
            "texture_both",
            "texture index + texture vec4 rows",
            &[2, 3, 4],
        ),
    ] {
        let pipe = gpu.pipeline(&shader, entry);
        let entries: Vec<wgpu::BindGroupEntry> = bindings
            .iter()
            .map(|&b| wgpu::BindGroupEntry {
                binding: b,
                resource: match b {
                    0 => rows_buf.binding(),
                    1 => index_buf.binding(),
                    2 => out.binding(),
                    3 => wgpu::BindingResource::TextureView(&rows_tex),
                    _ => wgpu::BindingResource::TextureView(&index_tex),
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
        if entry != "index_only" {
            let got = gpu.read(&out);
            match &reference {
                None => reference = Some(got),
                Some(r) => assert!(
                    bytemuck::cast_slice::<_, u32>(r) == bytemuck::cast_slice::<_, u32>(&got),
                    "{entry} differs from the storage-buffer sums"
                ),
            }
        }
        let mut best = f64::INFINITY;
        for _ in 0..5 {
            let t = Instant::now();
            run();
            best = best.min(t.elapsed().as_secs_f64());
        }
        let ns = best * 1e9 / (QUERIES * PER) as f64;
        println!(
            "{what}: {:.2} ms, {ns:.2} ns per row and invocation",
            best * 1e3
        );
    }
}
