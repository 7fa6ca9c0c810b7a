//! `lf train --arch dmcf`: DMCF's Liquid3d network (Prantl et al. 2022) on a dataset in the
//! `generate` layout with DMCF's recipe (`lf_train::dmcf_trainer`), through the same run
//! directory, log, validation line, checkpoints and exact resume as the other networks.
//! `--init` fine-tunes a DMCF model file (the published weights, or a run's model or
//! checkpoint); without it the network starts from DMCF's initialisers (`init_dmcf`).

use std::path::Path;

use lf_sim::dmcf::{DMCF, Dmcf};
use lf_train::dmcf_trainer::{DmcfTrainer, JITTER, PAPER_ITERATIONS};
use lf_train::run::{RunDir, trim_log};

use crate::CliResult;
use crate::train::{TrainArgs, drive, splits};

/// The flags of the other architectures, which DMCF has no use for. `--schedule-iterations`
/// (DMCF's LR and window schedules scaled to that many iterations) and `--noise-position`
/// (the input positions' jitter σ, DMCF's 1 mm by default) it takes.
fn refuse_other_flags(a: &TrainArgs) -> CliResult {
    let given = [
        (a.channels.is_some(), "--channels"),
        (a.kernel_size.is_some(), "--kernel-size"),
        (a.radius_scale.is_some(), "--radius-scale"),
        (a.noise_velocity.is_some(), "--noise-velocity"),
        (a.impact_share.is_some(), "--impact-share"),
        (a.wall_weight.is_some(), "--wall-weight"),
        (a.unroll.is_some(), "--unroll"),
        (a.step_decay.is_some(), "--step-decay"),
        (a.through_positions.is_some(), "--through-positions"),
        (a.pushforward.is_some(), "--pushforward"),
    ];
    if let Some((_, f)) = given.iter().find(|(on, _)| *on) {
        return Err(format!(
            "{f}: a cconv flag; --arch dmcf does not take it (DMCF's network and unroll are \
             fixed; --schedule-iterations scales its schedules)"
        )
        .into());
    }
    // DMCF takes `--lr` (its schedule's base) of GNS's flags.
    if let Some(flag) = a.gns.given().into_iter().find(|&f| f != "--lr") {
        return Err(format!("{flag}: a GNS flag; --arch dmcf does not take it").into());
    }
    if let Some(lr) = a.gns.lr
        && !(lr.is_finite() && lr > 0.0)
    {
        return Err(format!("--lr: {lr} is not a positive learning rate").into());
    }
    if a.preset != "small" {
        return Err(format!(
            "--preset {}: DMCF's network has one shape (Liquid3d); drop --preset",
            a.preset
        )
        .into());
    }
    Ok(())
}

/// The weights of a DMCF model or checkpoint file.
fn init_from(path: &Path) -> CliResult<Dmcf> {
    let bytes = std::fs::read(path).map_err(|e| format!("--init {}: {e}", path.display()))?;
    let arch =
        lf_sim::learned::architecture_of(&bytes, path).map_err(|e| format!("--init: {e}"))?;
    if arch != DMCF {
        return Err(format!(
            "--init {}: weights of a `{arch}` network, this run trains `{DMCF}`",
            path.display()
        )
        .into());
    }
    Ok(Dmcf::from_bytes(&bytes, path).map_err(|e| format!("--init: {e}"))?)
}

/// `lf train --arch dmcf`, alone or as one of `group`'s ranks (`crate::ranks`).
pub fn train(adapter: Option<&str>, a: TrainArgs, group: crate::ranks::Group) -> CliResult {
    refuse_other_flags(&a)?;
    if let Some(s) = a.noise_position
        && !(s.is_finite() && s >= 0.0)
    {
        return Err(
            format!("--noise-position: {s} is not a finite, non-negative deviation").into(),
        );
    }
    if a.schedule_iterations == Some(0) {
        return Err("--schedule-iterations: must be at least 1".into());
    }
    let (mut train, mut valid) = (Vec::new(), Vec::new());
    for d in &a.data {
        let (t, v) = splits(d)?;
        train.extend(t);
        valid.extend(v);
    }
    let ckpt = lf_train::run::checkpoint_path(&a.out);
    let resume = ckpt.exists();
    // Everything that can refuse the run does so before the run directory exists.
    let fresh = match (resume, &a.init) {
        (true, _) => None,
        (false, Some(path)) => Some(init_from(path)?),
        (false, None) => Some(lf_train::init_dmcf(a.seed)),
    };
    let metrics = crate::live::Topic::Json(lf_train::run::METRICS_TOPIC);
    if group.as_ref().is_none_or(|g| g.rank() == 0) {
        crate::live::start(&a.live, &[metrics])?;
    }
    let gpu = crate::ranks::open_gpu(adapter, group.as_deref())?;
    let dir = RunDir::open_in(&a.out, group)?;
    // What each rank was asked for; in a split run every rank then takes rank 0's trainer
    // (its flags applied below).
    let asked = serde_json::json!({
        "batch": a.batch(), "seed": a.seed, "resume": resume,
        "init": a.init.as_ref().map(|p| p.display().to_string()),
        "schedule_iterations": a.schedule_iterations, "jitter": a.noise_position,
        "lr": a.gns.lr,
    });
    let mine = match fresh {
        _ if !dir.writes() => None,
        Some(dmcf) => {
            let _ = std::fs::remove_file(dir.log());
            let mut t = DmcfTrainer::new(&gpu, dmcf, a.batch(), a.seed)?;
            t.set_schedule_iterations(a.schedule_iterations.unwrap_or(PAPER_ITERATIONS));
            t.jitter = a.noise_position.unwrap_or(JITTER);
            if let Some(lr) = a.gns.lr {
                t.schedule.base_lr = lr;
            }
            Some(t)
        }
        None => {
            let mut t = DmcfTrainer::load(&gpu, &ckpt)?;
            trim_log(&dir.log(), t.iteration)?;
            eprintln!("resuming {} at iteration {}", ckpt.display(), t.iteration);
            if let Some(init) = &a.init {
                eprintln!("--init {}: ignored, the run resumes", init.display());
            }
            if let Some(n) = a.schedule_iterations
                && n != t.schedule_iterations
            {
                eprintln!(
                    "DMCF's schedules scaled to {n} iterations (was {})",
                    t.schedule_iterations
                );
                t.set_schedule_iterations(n);
            }
            if let Some(s) = a.noise_position
                && s != t.jitter
            {
                eprintln!("input position jitter σ {s} m (was {})", t.jitter);
                t.jitter = s;
            }
            Some(t)
        }
    };
    let load = |b: &[u8]| DmcfTrainer::from_checkpoint_bytes(&gpu, b, &ckpt);
    let mut trainer = dir.share(&asked, mine, load)?;
    let long = trainer.windows.long.max(trainer.windows.short);
    let windows: usize = train.iter().map(|s| s.unroll_windows(long)).sum();
    if windows == 0 {
        return Err(format!(
            "--data: no training scene has the {} frames a window of {long} steps needs",
            long + 1
        )
        .into());
    }
    let w = trainer.windows;
    eprintln!(
        "training dmcf {} → {} iterations, batch {}, {} scenes / {windows} windows of {long} \
         steps ({} validation scenes); schedules over {} iterations: lr {:e} halved after {:?}, \
         windows of {} steps then {} from {} (blended over {}); jitter σ {} m, rotation {}",
        trainer.iteration,
        a.iterations,
        trainer.batch,
        train.len(),
        valid.len(),
        trainer.schedule_iterations,
        trainer.schedule.base_lr,
        trainer.schedule.boundaries,
        w.short,
        w.long,
        w.switch,
        w.blend,
        trainer.jitter,
        if trainer.rotate { "about y" } else { "off" },
    );
    drive(&gpu, &mut trainer, &train, &valid, &dir, &a)
}
