//! The four Open3D reference cases of `cconv_layer_cases.safetensors`: CPU twin and GPU
//! layer against the real op's output, max abs error / max abs value ≤ 1e-5.
mod common;

use common::{ConvCase, fixture, gpu, rel_err, run_gpu_path};
use lf_nn::{ConvPath, cconv_forward_cpu};

fn check_case(name: &str) {
    lf_test_support::require_shared!(common::FIXTURE);
    // Options from the header, lists by the CPU search with counts checked.
    let c = fixture(name);
    let want = c.output;
    let case = ConvCase {
        opts: c.opts,
        inp_pos: c.inp_pos,
        inp_feat: c.inp_feat,
        out_pos: c.out_pos,
        kernel: c.kernel,
        bias: c.bias,
        csr: c.csr,
    };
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
