//! The four Open3D reference cases of `cconv_layer_cases.safetensors`: CPU twin and GPU
//! layer against the real op's output, max abs error / max abs value ≤ 1e-5.
mod common;

use common::{ConvCase, gpu, rel_err, run_gpu_path};
use lf_nn::{CConvOptions, ConvPath, CoordinateMapping, Interpolation, Window, cconv_forward_cpu};
use safetensors::SafeTensors;

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/fixtures/dlf/cconv_layer_cases.safetensors"
);

fn f32s(st: &SafeTensors<'_>, name: &str) -> (Vec<f32>, Vec<usize>) {
    let t = st
        .tensor(name)
        .unwrap_or_else(|e| panic!("{FIXTURE}: tensor {name}: {e}"));
    (bytemuck::pod_collect_to_vec(t.data()), t.shape().to_vec())
}

fn points(v: &[f32]) -> Vec<[f32; 3]> {
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

/// Options of one case from the header's `cases` metadata.
fn options(meta: &serde_json::Value, offset: [f32; 3], kernel_shape: &[usize]) -> CConvOptions {
    let s = |k: &str| {
        meta[k]
            .as_str()
            .unwrap_or_else(|| panic!("case field {k}"))
            .to_string()
    };
    let b = |k: &str| s(k) == "True";
    CConvOptions {
        coordinate_mapping: match s("mapping").as_str() {
            "ball_to_cube_volume_preserving" => CoordinateMapping::BallToCubeVolumePreserving,
            "ball_to_cube_radial" => CoordinateMapping::BallToCubeRadial,
            "identity" => CoordinateMapping::Identity,
            m => panic!("mapping {m}"),
        },
        interpolation: match s("interp").as_str() {
            "linear" => Interpolation::Linear,
            "linear_border" => Interpolation::LinearBorder,
            "nearest_neighbor" => Interpolation::NearestNeighbor,
            m => panic!("interp {m}"),
        },
        window: b("window").then_some(Window::Poly6),
        normalize: b("normalize"),
        align_corners: b("align"),
        offset,
        ignore_query_points: b("ignore"),
        extent: s("extent").parse().unwrap(),
        kernel_size: [kernel_shape[0], kernel_shape[1], kernel_shape[2]],
        in_channels: kernel_shape[3],
        out_channels: kernel_shape[4],
    }
}

fn check_case(name: &str) {
    let bytes = std::fs::read(FIXTURE).expect("fixture");
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let cases: serde_json::Value =
        serde_json::from_str(&header.metadata().as_ref().unwrap()["cases"]).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let t = |k: &str| f32s(&st, &format!("{name}.{k}"));
    let (kernel, kshape) = t("kernel");
    let (off, _) = t("offset");
    let opts = options(&cases[name], [off[0], off[1], off[2]], &kshape);
    let inp_pos = points(&t("inp_positions").0);
    let out_pos = points(&t("out_positions").0);
    let csr = lf_grid::neighbors_cpu(&inp_pos, &out_pos, opts.radius(), opts.ignore_query_points);
    let counts = st.tensor(&format!("{name}.neighbor_counts")).unwrap();
    let counts: Vec<i32> = bytemuck::pod_collect_to_vec(counts.data());
    let ours: Vec<i32> = (0..csr.rows())
        .map(|i| csr.neighbors(i).len() as i32)
        .collect();
    assert_eq!(ours, counts, "{name}: neighbour counts");
    let case = ConvCase {
        opts,
        inp_pos,
        inp_feat: t("inp_features").0,
        out_pos,
        kernel,
        bias: t("bias").0,
        csr,
    };
    let (want, _) = t("output");

    let cpu = cconv_forward_cpu(
        &case.opts,
        &case.inp_pos,
        &case.inp_feat,
        &case.out_pos,
        &case.csr,
        &case.kernel,
        &case.bias,
    );
    let gpu = gpu();
    let ec = rel_err(&cpu, &want);
    assert!(ec <= 1e-5, "{name}: CPU twin rel err {ec}");
    let twin_t = lf_nn::cconv_forward_transform_cpu(
        &case.opts,
        &case.inp_pos,
        &case.inp_feat,
        &case.out_pos,
        &case.csr,
        &case.kernel,
        &case.bias,
    );
    let et = rel_err(&twin_t, &want);
    assert!(et <= 1e-5, "{name}: transform CPU twin rel err {et}");
    for (path, twin) in [
        (ConvPath::Columns, &cpu),
        (ConvPath::TransformGather, &twin_t),
    ] {
        let dev = run_gpu_path(&gpu, &case, None, path);
        let eg = rel_err(&dev, &want);
        eprintln!(
            "{name} {path:?}: rel err CPU twin {:.3e}, GPU {eg:.3e}, GPU vs its CPU twin {:.3e}",
            rel_err(twin, &want),
            rel_err(&dev, twin)
        );
        assert!(eg <= 1e-5, "{name} {path:?}: GPU rel err {eg}");
    }
}

#[test]
fn dlf() {
    check_case("dlf");
}
#[test]
fn radial_normalized() {
    check_case("radial_normalized");
}
#[test]
fn identity_nearest() {
    check_case("identity_nearest");
}
#[test]
fn border_unaligned() {
    check_case("border_unaligned");
}
