//! The plumbing itself: adapter, upload, a 2-D-wrapped dispatch and readback.
use lf_gpu::{Shader, dispatch};

const DOUBLE: Shader = Shader {
    name: "smoke_double",
    source: r#"
//!include index
@group(0) @binding(0) var<storage, read_write> xs: array<f32>;
@group(0) @binding(1) var<uniform> n: vec4<u32>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_index(gid, nwg);
    if (i < n.x) { xs[i] = 2.0 * xs[i] + 1.0; }
}
"#,
};

#[test]
fn doubles_past_one_row_of_workgroups() {
    let gpu = lf_test_support::gpu();
    // More than 65535 workgroups of 64, so the grid wraps into a second dimension.
    let n = 65535 * 64 + 1000;
    let data: Vec<f32> = (0..n).map(|i| (i % 1000) as f32).collect();
    let buf = gpu.upload("xs", &data);
    let params = gpu.uniform("n", &[n as u32, 0, 0, 0]);
    let pipe = gpu.pipeline(&DOUBLE, "main");
    let bind = gpu.bind(&pipe, &[buf.binding(), params.as_entire_binding()]);
    let mut enc = gpu.encoder();
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        dispatch(&mut pass, &pipe, &bind, n as u32);
    }
    gpu.submit(enc);
    let out = gpu.read(&buf);
    for (i, (a, b)) in data.iter().zip(&out).enumerate() {
        assert_eq!(*b, 2.0 * a + 1.0, "element {i}");
    }
}
