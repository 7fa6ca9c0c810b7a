//! Our example scenes against the DLF reference fixture (`../shared/fixtures/dlf/`, made by
//! `peers/dlf_reference.py` with Open3D). Skipped, saying so, when the fixture is not there
//! (an error instead under `CI` or `LF_REQUIRE_SHARED`).

use std::path::PathBuf;

use lf_scene::Scene;
use safetensors::SafeTensors;

fn fixture(name: &str) -> Vec<u8> {
    let path = lf_test_support::shared_path("fixtures/dlf").join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn f32s(st: &SafeTensors, name: &str) -> Vec<[f32; 3]> {
    let t = st.tensor(name).unwrap();
    assert_eq!(t.dtype(), safetensors::Dtype::F32);
    t.data()
        .chunks_exact(12)
        .map(|c| {
            std::array::from_fn(|k| f32::from_le_bytes(c[4 * k..4 * k + 4].try_into().unwrap()))
        })
        .collect()
}

fn scene(name: &str) -> Scene {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../assets/scenes")
        .join(name);
    Scene::load(p).unwrap()
}

#[test]
fn example_scenes_match_the_reference_set_up() {
    lf_test_support::require_shared!("fixtures/dlf/dlf_rollout_small.safetensors");
    lf_test_support::require_shared!("fixtures/dlf/dlf_rollout_full.safetensors");
    for (file, scene_name, n) in [
        ("dlf_rollout_small.safetensors", "example_small.json", 1000),
        ("dlf_rollout_full.safetensors", "example.json", 8000),
    ] {
        let bytes = fixture(file);
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let s = scene(scene_name);
        let fluid = s.initial_fluid();

        // Fluid: same grid, same order, same bits.
        let x0 = f32s(&st, "fluid_positions0");
        assert_eq!(x0.len(), n);
        assert_eq!(
            fluid.positions, x0,
            "{scene_name}: fluid positions differ from {file}"
        );
        assert_eq!(fluid.velocities, f32s(&st, "fluid_velocities0"));

        // Boundary: same count (Open3D's RNG differs, so points do not), same surface,
        // and the fixture's normals point into the box just like ours.
        let bp = f32s(&st, "box_positions");
        let bn = f32s(&st, "box_normals");
        assert_eq!(bp.len(), s.boundary().len());
        for pts in [(&bp, &bn), (&s.boundary().positions, &s.boundary().normals)] {
            for (p, q) in pts.0.iter().zip(pts.1) {
                let to_centre = [-p[0], 2.0 - p[1], -p[2]];
                assert!((0..3).map(|k| q[k] * to_centre[k]).sum::<f32>() > 0.0);
            }
        }
        // Per face, the normal is the inward axis: compare on points away from edges.
        let face_normal = |p: [f32; 3]| -> Option<[f32; 3]> {
            let e = 1e-5;
            let interior = |a: f32, lo: f32, hi: f32| a > lo + 0.01 && a < hi - 0.01;
            if p[1].abs() < e && interior(p[0], -1.0, 1.0) && interior(p[2], -1.0, 1.0) {
                Some([0.0, 1.0, 0.0])
            } else if (p[0] - 1.0).abs() < e
                && interior(p[1], 0.0, 4.0)
                && interior(p[2], -1.0, 1.0)
            {
                Some([-1.0, 0.0, 0.0])
            } else {
                None
            }
        };
        for (pts, nrm) in [(&bp, &bn), (&s.boundary().positions, &s.boundary().normals)] {
            let mut checked = 0;
            for (p, q) in pts.iter().zip(nrm.iter()) {
                if let Some(f) = face_normal(*p) {
                    assert!(
                        (0..3).all(|k| (q[k] - f[k]).abs() < 1e-6),
                        "{p:?}: {q:?} vs {f:?}"
                    );
                    checked += 1;
                }
            }
            assert!(checked > 1000);
        }
    }
}
