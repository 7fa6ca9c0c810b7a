//! Adam: GPU against its CPU twin, the closed-form constant-gradient case, determinism,
//! and checkpoint restore continuing bit for bit.

use lf_gpu::Gpu;
use lf_test_support::gpu;
use lf_train::{Adam, AdamConfig, AdamState, SplitMix64, adam_step_cpu};

/// Not a multiple of 64, so the kernel's tail guard is exercised.
const N: usize = 1000;

fn random(rng: &mut SplitMix64, n: usize, a: f32) -> Vec<f32> {
    (0..n).map(|_| rng.uniform_f32(-a, a)).collect()
}

/// Gradients spanning magnitudes 1e-4..1e1 and both signs, a few exactly zero.
fn grads(rng: &mut SplitMix64, n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| {
            if i % 97 == 0 {
                return 0.0;
            }
            let mag = 10f64.powf(-4.0 + 5.0 * rng.next_f64()) as f32;
            if rng.next_u64() & 1 == 0 { mag } else { -mag }
        })
        .collect()
}

/// Runs `steps` GPU steps from `params0` on the gradient stream of `seed`.
fn run_gpu(gpu: &Gpu, params0: &[f32], seed: u64, steps: u64) -> (Vec<f32>, AdamState) {
    let mut rng = SplitMix64::new(seed);
    let p = gpu.upload("params", params0);
    let g = gpu.zeros::<f32>("grads", params0.len());
    let mut adam = Adam::new(gpu, AdamConfig::default(), params0.len());
    for t in 0..steps {
        gpu.write(&g, &grads(&mut rng, params0.len()));
        adam.step(gpu, &p, &g, 1e-3 * 0.5f64.powi(t as i32 % 3));
    }
    (gpu.read(&p), adam.state(gpu))
}

#[test]
fn gpu_matches_cpu_over_20_steps() {
    let gpu = gpu();
    let params0 = random(&mut SplitMix64::new(1), N, 0.05);
    let (p_gpu, s_gpu) = run_gpu(&gpu, &params0, 2, 20);

    let mut rng = SplitMix64::new(2);
    let mut p = params0.clone();
    let mut s = AdamState::new(N);
    for t in 0..20u64 {
        let g = grads(&mut rng, N);
        adam_step_cpu(
            &AdamConfig::default(),
            &mut s,
            &mut p,
            &g,
            1e-3 * 0.5f64.powi(t as i32 % 3),
        );
    }
    assert_eq!(s_gpu.step, 20);
    // The GPU may fuse multiply-adds and WGSL's sqrt and division are not correctly
    // rounded, so allow a few ulps: moments to 1e-5 relative, parameters (moved ~1e-3
    // per step, ~2e-2 in all) to 1e-7 absolute, ~30 ulps of 0.05.
    let rel = |a: f32, b: f32| (a - b).abs() / a.abs().max(b.abs()).max(1e-30);
    for i in 0..N {
        assert!(
            rel(s_gpu.m[i], s.m[i]) < 1e-5,
            "m[{i}]: {} vs {}",
            s_gpu.m[i],
            s.m[i]
        );
        assert!(
            rel(s_gpu.v[i], s.v[i]) < 1e-5,
            "v[{i}]: {} vs {}",
            s_gpu.v[i],
            s.v[i]
        );
        assert!(
            (p_gpu[i] - p[i]).abs() < 1e-7,
            "p[{i}]: {} vs {}",
            p_gpu[i],
            p[i]
        );
    }
    // And the steps did move the parameters.
    let moved = (0..N).filter(|&i| (p[i] - params0[i]).abs() > 1e-3).count();
    assert!(moved > N / 2, "only {moved} parameters moved");
}

#[test]
fn constant_gradient_moves_by_lr_sign() {
    // m̂ = g and v̂ = g² exactly in real arithmetic, so every step is lr·g/(|g| + eps).
    let gpu = gpu();
    let cfg = AdamConfig::default();
    let lr = 1e-3;
    let g: Vec<f32> = (0..N)
        .map(|i| {
            if i % 2 == 0 {
                0.3 + i as f32
            } else {
                -0.02 * (1 + i) as f32
            }
        })
        .collect();
    let params0 = vec![0.0f32; N];
    let p = gpu.upload("params", &params0);
    let gb = gpu.upload("grads", &g);
    let mut adam = Adam::new(&gpu, cfg, N);
    let mut cpu_p = params0.clone();
    let mut cpu_s = AdamState::new(N);
    for step in 1..=10 {
        adam.step(&gpu, &p, &gb, lr);
        adam_step_cpu(&cfg, &mut cpu_s, &mut cpu_p, &g, lr);
        let got = gpu.read(&p);
        for i in 0..N {
            let want = -(step as f64) * lr * g[i] as f64 / (g[i].abs() as f64 + cfg.eps);
            // |g| ≥ 0.02 here, so eps shifts the step by < 5e-5 relative; f32 rounding
            // over 10 steps stays well under 1e-5 relative.
            for (who, x) in [("gpu", got[i]), ("cpu", cpu_p[i])] {
                assert!(
                    ((x as f64 - want) / want).abs() < 1e-5,
                    "{who} step {step} p[{i}] = {x}, want {want}"
                );
            }
            if step == 1 {
                assert!(
                    ((got[i] as f64).abs() - lr).abs() < 1e-4 * lr,
                    "first step ≈ lr"
                );
                assert_eq!(got[i].signum(), -g[i].signum());
            }
        }
    }
}

#[test]
fn gpu_is_deterministic() {
    let gpu = gpu();
    let params0 = random(&mut SplitMix64::new(5), N, 0.05);
    let (a, sa) = run_gpu(&gpu, &params0, 6, 8);
    let (b, sb) = run_gpu(&gpu, &params0, 6, 8);
    let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(bits(&sa.m), bits(&sb.m));
    assert_eq!(bits(&sa.v), bits(&sb.v));
    assert_eq!(sa.step, sb.step);
}

#[test]
fn restored_optimiser_continues_bitwise() {
    let gpu = gpu();
    let cfg = AdamConfig::default();
    let params0 = random(&mut SplitMix64::new(9), N, 0.05);
    let mut rng = SplitMix64::new(10);
    let gs: Vec<Vec<f32>> = (0..12).map(|_| grads(&mut rng, N)).collect();
    let lr = |t: usize| if t < 6 { 1e-3 } else { 5e-4 };

    // Uninterrupted: 12 steps.
    let p = gpu.upload("params", &params0);
    let g = gpu.zeros::<f32>("grads", N);
    let mut adam = Adam::new(&gpu, cfg, N);
    for (t, gt) in gs.iter().enumerate() {
        gpu.write(&g, gt);
        adam.step(&gpu, &p, &g, lr(t));
    }
    let straight = (gpu.read(&p), adam.state(&gpu));

    // 7 steps, checkpoint to the host, drop everything, restore and finish.
    let p = gpu.upload("params", &params0);
    let mut adam = Adam::new(&gpu, cfg, N);
    for (t, gt) in gs.iter().enumerate().take(7) {
        gpu.write(&g, gt);
        adam.step(&gpu, &p, &g, lr(t));
    }
    let (ckpt_p, ckpt_s) = (gpu.read(&p), adam.state(&gpu));
    assert_eq!(ckpt_s.step, 7);
    drop((p, adam));
    let p = gpu.upload("params", &ckpt_p);
    let mut adam = Adam::from_state(&gpu, cfg, &ckpt_s);
    for (t, gt) in gs.iter().enumerate().skip(7) {
        gpu.write(&g, gt);
        adam.step(&gpu, &p, &g, lr(t));
    }
    let resumed = (gpu.read(&p), adam.state(&gpu));

    let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&resumed.0), bits(&straight.0));
    assert_eq!(bits(&resumed.1.m), bits(&straight.1.m));
    assert_eq!(bits(&resumed.1.v), bits(&straight.1.v));
    assert_eq!(resumed.1.step, 12);
}

#[test]
fn cpu_restore_continues_bitwise() {
    // The twin's state is plain data, so a clone is a checkpoint.
    let cfg = AdamConfig::default();
    let mut rng = SplitMix64::new(3);
    let mut p = random(&mut rng, 64, 0.05);
    let mut s = AdamState::new(64);
    let gs: Vec<Vec<f32>> = (0..6).map(|_| grads(&mut rng, 64)).collect();
    for g in &gs[..3] {
        adam_step_cpu(&cfg, &mut s, &mut p, g, 1e-3);
    }
    let (mut p2, mut s2) = (p.clone(), s.clone());
    for g in &gs[3..] {
        adam_step_cpu(&cfg, &mut s, &mut p, g, 1e-3);
        adam_step_cpu(&cfg, &mut s2, &mut p2, g, 1e-3);
    }
    assert_eq!(p, p2);
    assert_eq!(s, s2);
}
