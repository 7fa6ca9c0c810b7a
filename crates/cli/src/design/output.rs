//! What `lf design --out DIR` writes, each file through `lf_data::atomic` (a temporary
//! renamed when complete): `design.jsonl` (one line per evaluated design), `design.mcap`
//! (the same on `/design/iterations`, and the obstacle or the fluid's initial state per
//! iteration), `best_scene.json` with its OBJ files (the CConv scene format),
//! `best_rollout.mcap` (the learned simulator's rollout of the best design) and
//! `summary.json`.

use std::collections::BTreeMap;
use std::path::Path;

use lf_data::{BOUNDARY_TOPIC, FLUID_TOPIC, RolloutWriter};
use lf_scene::{BoxFaces, Mesh};
use serde_json::{Value, json};

use super::obstacle::container_mesh;
use super::optimize::Record;
use super::problem::{Obstacle, Problem};
use super::task::{Kind, fluid_max};
use crate::{CliResult, atomic_write};

pub fn write_all(
    dir: &Path,
    problem: &mut Problem,
    records: &[&Record],
    best: &[f32],
    summary: &Value,
) -> CliResult {
    std::fs::create_dir_all(dir)
        .map_err(|e| format!("{}: cannot create the folder: {e}", dir.display()))?;
    let names = &problem.task.names;

    // The iterations as JSON lines.
    let mut jsonl = String::new();
    for r in records {
        let line = json!({
            "method": r.method,
            "iteration": r.iteration,
            "loss": r.loss,
            "params": names.iter().cloned().zip(r.params.iter().copied()).collect::<BTreeMap<_, _>>(),
            "grad_norm": r.grad_norm,
        });
        jsonl.push_str(&line.to_string());
        jsonl.push('\n');
    }

    // The best design as a scene.
    let r = problem.task.radius;
    let c = &problem.task.common.container;
    let f = &problem.task.common.fluid;
    let fmax = fluid_max(f, r);
    let s = problem.scene(best);
    let mut walls = vec![json!({"path": "container.obj", "translation": [0.0, 0.0, 0.0]})];
    let mut objs = vec![(
        "container.obj",
        container_mesh(c.min, c.max).to_obj("lf design: the container"),
    )];
    let (translation, velocity) = match &problem.task.kind {
        Kind::Identify(_) => ([best[3], best[4], best[5]], [best[0], best[1], best[2]]),
        Kind::Direct { field, .. } => {
            let Some(Obstacle::Heightfield(o)) = s.obstacle.as_ref() else {
                unreachable!("direct samples a heightfield")
            };
            objs.push((
                "obstacle.obj",
                field
                    .mesh(o)
                    .to_obj("lf design: the best obstacle (heightfield)"),
            ));
            walls.push(json!({"path": "obstacle.obj", "translation": [0.0, 0.0, 0.0]}));
            ([0.0; 3], f.velocity)
        }
        Kind::Contain { cup, .. } => {
            objs.push((
                "obstacle.obj",
                cup.mesh(best)
                    .to_obj("lf design: the best cup (a revolved profile, open at the top)"),
            ));
            walls.push(json!({"path": "obstacle.obj", "translation": [0.0, 0.0, 0.0]}));
            ([0.0; 3], f.velocity)
        }
    };
    let d = |v: f32| v as f64;
    let block = Mesh::cuboid(
        glam::DVec3::new(d(f.min[0] - r), d(f.min[1] - r), d(f.min[2] - r)),
        glam::DVec3::new(d(fmax[0] + r), d(fmax[1] + r), d(fmax[2] + r)),
        BoxFaces::ALL,
    );
    objs.push(("fluid.obj", block.to_obj("lf design: the fluid block")));
    let scene = json!({
        "name": format!("lf design {}: best design of {}", problem.task.task_name(), problem.task.file.display()),
        "walls": walls,
        "fluids": [{"path": "fluid.obj", "translation": translation, "velocity": velocity,
                    "start": 0, "stop": 1, "step": 1}],
    });

    // Everything in memory is ready; now the files, each atomically.
    let mut meta = BTreeMap::new();
    meta.insert("task".to_string(), problem.task.task_name().to_string());
    meta.insert("file".to_string(), problem.task.file.display().to_string());
    meta.insert("parameters".to_string(), names.join(","));
    let mut m = RolloutWriter::create(dir.join("design.mcap"), meta.clone())?;
    for (i, rec) in records.iter().enumerate() {
        let topic = format!("/design/{}/iterations", rec.method);
        let mut fields: Vec<(String, Vec<f32>)> = vec![
            ("loss".into(), vec![rec.loss]),
            ("grad_norm".into(), vec![rec.grad_norm.unwrap_or(f32::NAN)]),
            ("iteration".into(), vec![rec.iteration as f32]),
        ];
        for (n, v) in names.iter().zip(&rec.params) {
            fields.push((n.clone(), vec![*v]));
        }
        let refs: Vec<(&str, &[f32])> = fields
            .iter()
            .map(|(n, v)| (n.as_str(), v.as_slice()))
            .collect();
        m.write_frame(&topic, i as f64, &[[0.0; 3]], &refs)?;
        let sc = problem.scene(&rec.params);
        match &sc.obstacle {
            Some(o) => {
                let col = |c: usize| o.normals().iter().map(|n| n[c]).collect::<Vec<_>>();
                let (nx, ny, nz) = (col(0), col(1), col(2));
                m.write_frame(
                    &format!("/design/{}/obstacle", rec.method),
                    i as f64,
                    o.points(),
                    &[("nx", &nx), ("ny", &ny), ("nz", &nz)],
                )?;
            }
            None => m.write_frame(
                &format!("/design/{}/initial_fluid", rec.method),
                i as f64,
                &sc.init.x,
                &[],
            )?,
        }
    }

    let states = problem.rollout(best)?;
    let mut w = RolloutWriter::create(dir.join("best_rollout.mcap"), meta)?;
    let col = |c: usize| s.boundary.normals.iter().map(|n| n[c]).collect::<Vec<_>>();
    let (nx, ny, nz) = (col(0), col(1), col(2));
    w.write_frame(
        BOUNDARY_TOPIC,
        0.0,
        &s.boundary.points,
        &[("nx", &nx), ("ny", &ny), ("nz", &nz)],
    )?;
    for (k, st) in states.iter().enumerate() {
        let speed: Vec<f32> =
            st.v.iter()
                .map(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
                .collect();
        w.write_frame(
            FLUID_TOPIC,
            k as f64 * problem.dt as f64,
            &st.x,
            &[("speed", &speed)],
        )?;
    }
    for (k, obs) in &problem.observed {
        w.write_frame("/observed", *k as f64 * problem.dt as f64, obs, &[])?;
    }

    atomic_write(&dir.join("design.jsonl"), jsonl.as_bytes())?;
    for (name, text) in &objs {
        atomic_write(&dir.join(name), text.as_bytes())?;
    }
    atomic_write(
        &dir.join("best_scene.json"),
        serde_json::to_string_pretty(&scene)?.as_bytes(),
    )?;
    atomic_write(
        &dir.join("summary.json"),
        serde_json::to_string_pretty(summary)?.as_bytes(),
    )?;
    m.finish()?;
    w.finish()?;
    Ok(())
}
