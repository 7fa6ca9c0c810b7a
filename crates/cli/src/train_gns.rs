//! `lf train --arch gns`: GNS on a dataset in the `generate` layout with LagrangeBench's
//! recipe (`lf_train::gns`), through the same run directory, log, validation line,
//! checkpoints and exact resume as the CConv network.

use lf_sim::gns::{Gns, GnsConfig};
use lf_train::gns::{GnsTrainer, MAX_PUSHFORWARD, dataset_statistics, windows};
use lf_train::run::{RunDir, trim_log};

use crate::CliResult;
use crate::train::{TrainArgs, drive, splits};

/// The flags of `--arch gns` (each refused with another architecture).
#[derive(clap::Args, Default)]
pub struct GnsArgs {
    /// GNS: latent width (the preset's: paper 128, small 64, tiny 32).
    #[arg(long)]
    latent: Option<usize>,
    /// GNS: interaction blocks (paper 10, small 4, tiny 2).
    #[arg(long)]
    blocks: Option<usize>,
    /// GNS: connectivity radius in m (default 0.0725, 1.45 particle spacings of the
    /// paper's data, as LagrangeBench's datasets).
    #[arg(long)]
    gns_radius: Option<f32>,
    /// GNS: the random-walk noise's std on the newest input position, in m (frame units;
    /// LagrangeBench 3e-4, the paper 6.7e-4). Default 3e-4.
    #[arg(long)]
    noise_std: Option<f32>,
    /// GNS: the boundary's points as graph nodes too (LagrangeBench's walls); without
    /// (the default for box containers) the walls enter through the wall distances.
    #[arg(long)]
    wall_particles: bool,
    /// GNS: wall distances to the training container's walls, which every scene must
    /// share (LagrangeBench's fixed domain); without (the default) each scene's own box,
    /// so one model serves containers of any size.
    #[arg(long)]
    fixed_bounds: bool,
    /// GNS and DMCF: learning rate at iteration 0 (LagrangeBench's 1e-4, decaying; DMCF's
    /// 1e-3, halved from 20k of 50k on: fine-tuning the published weights wants less).
    #[arg(long)]
    pub(crate) lr: Option<f64>,
    /// GNS: the rate's floor (LagrangeBench 1e-6).
    #[arg(long)]
    lr_final: Option<f64>,
    /// GNS: iterations over which the rate falls tenfold (LagrangeBench 1e5).
    #[arg(long)]
    lr_decay_steps: Option<u64>,
}

impl GnsArgs {
    /// The GNS flags given.
    pub(crate) fn given(&self) -> Vec<&'static str> {
        let mut v = Vec::new();
        let mut flag = |on: bool, name| {
            if on {
                v.push(name)
            }
        };
        flag(self.latent.is_some(), "--latent");
        flag(self.blocks.is_some(), "--blocks");
        flag(self.gns_radius.is_some(), "--gns-radius");
        flag(self.noise_std.is_some(), "--noise-std");
        flag(self.wall_particles, "--wall-particles");
        flag(self.fixed_bounds, "--fixed-bounds");
        flag(self.lr.is_some(), "--lr");
        flag(self.lr_final.is_some(), "--lr-final");
        flag(self.lr_decay_steps.is_some(), "--lr-decay-steps");
        v
    }

    /// The CConv trainer takes none of these.
    pub fn refuse_with_cconv(&self) -> CliResult {
        match self.given().first() {
            Some(f) => Err(format!("{f}: a GNS flag; this run trains cconv (--arch gns?)").into()),
            None => Ok(()),
        }
    }
}

/// The CConv flags GNS has no use for.
fn refuse_cconv_flags(a: &TrainArgs) -> CliResult {
    let given = [
        (a.channels.is_some(), "--channels"),
        (a.kernel_size.is_some(), "--kernel-size"),
        (a.radius_scale.is_some(), "--radius-scale"),
        (a.schedule_iterations.is_some(), "--schedule-iterations"),
        (a.noise_position.is_some(), "--noise-position"),
        (a.noise_velocity.is_some(), "--noise-velocity"),
        (a.impact_share.is_some(), "--impact-share"),
        (a.wall_weight.is_some(), "--wall-weight"),
        (a.unroll.is_some(), "--unroll"),
        (a.step_decay.is_some(), "--step-decay"),
        (a.through_positions.is_some(), "--through-positions"),
    ];
    match given.iter().find(|(on, _)| *on) {
        Some((_, f)) => Err(format!("{f}: a cconv flag; --arch gns does not take it").into()),
        None => Ok(()),
    }
}

/// The GNS of a preset and the flags around the training data's statistics and bounds.
fn config(a: &TrainArgs, stats: [[f32; 3]; 4], bounds: [[f32; 2]; 3]) -> CliResult<GnsConfig> {
    let (latent, blocks) = match a.preset.as_str() {
        "paper" => (128, 10),
        "small" => (64, 4),
        "tiny" => (32, 2),
        other => {
            return Err(format!("--preset: unknown preset `{other}` (paper, small, tiny)").into());
        }
    };
    let g = &a.gns;
    let radius = g.gns_radius.unwrap_or(0.0725);
    if !(radius.is_finite() && radius > 0.0) {
        return Err(format!("--gns-radius: {radius} is not a positive length").into());
    }
    let noise = g.noise_std.unwrap_or(3e-4);
    if !(noise.is_finite() && noise >= 0.0) {
        return Err(format!("--noise-std: {noise} is not a finite, non-negative std").into());
    }
    let mut c = GnsConfig::lagrangebench(radius, bounds, stats);
    c.latent = g.latent.unwrap_or(latent);
    c.blocks = g.blocks.unwrap_or(blocks);
    if c.latent == 0 || c.blocks == 0 {
        return Err("--latent, --blocks: must be at least 1".into());
    }
    c.noise_std = noise;
    c.wall_particles = g.wall_particles;
    c.bounds_from_boundary = !g.fixed_bounds;
    // One type (fluid) without wall nodes: no embedding, as LagrangeBench.
    c.particle_types = if c.wall_particles { 2 } else { 1 };
    c.dt = 0.02;
    c.particle_radius = 0.025;
    Ok(c)
}

/// `lf train --arch gns`, alone or as one of `group`'s ranks (`crate::ranks`).
pub fn train(adapter: Option<&str>, a: TrainArgs, group: crate::ranks::Group) -> CliResult {
    refuse_cconv_flags(&a)?;
    if let Some(k) = a.pushforward
        && k > MAX_PUSHFORWARD
    {
        return Err(format!("--pushforward: {k} steps; at most {MAX_PUSHFORWARD} for gns").into());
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
    let fresh = if resume {
        None
    } else {
        let (stats, bounds) = dataset_statistics(&train, !a.gns.fixed_bounds)?;
        let config = config(&a, stats, bounds)?;
        let gns = match &a.init {
            Some(path) => {
                let bytes =
                    std::fs::read(path).map_err(|e| format!("--init {}: {e}", path.display()))?;
                let g = Gns::from_bytes(&bytes, path).map_err(|e| format!("--init: {e}"))?;
                if (
                    g.config.latent,
                    g.config.blocks,
                    g.config.history,
                    g.config.wall_particles,
                ) != (
                    config.latent,
                    config.blocks,
                    config.history,
                    config.wall_particles,
                ) {
                    return Err(format!(
                        "--init {}: weights of another network ({}), this run asks for {}",
                        path.display(),
                        g.config.to_json(),
                        config.to_json()
                    )
                    .into());
                }
                // The statistics and bounds are this data's.
                Gns {
                    config,
                    tensors: g.tensors,
                }
            }
            None => lf_train::init_gns(config, a.seed),
        };
        Some(gns)
    };
    let h = fresh.as_ref().map_or(5, |g| g.config.history);
    let total: usize = train.iter().map(|s| windows(s, h)).sum();
    if total == 0 {
        return Err(format!(
            "--data: no training scene has the {} frames a history of {h} velocities and its \
             target need",
            h + 2
        )
        .into());
    }
    let metrics = crate::live::Topic::Json(lf_train::run::METRICS_TOPIC);
    if group.as_ref().is_none_or(|g| g.rank() == 0) {
        crate::live::start(&a.live, &[metrics])?;
    }
    let gpu = crate::ranks::open_gpu(adapter, group.as_deref())?;
    let dir = RunDir::open_in(&a.out, group)?;
    // What each rank was asked for; in a split run every rank then takes rank 0's trainer.
    let asked = serde_json::json!({
        "network": fresh.as_ref().map(|g| g.config.to_json()),
        "batch": a.batch(), "seed": a.seed, "resume": resume,
    });
    let mine = match fresh {
        _ if !dir.writes() => None,
        Some(gns) => {
            let _ = std::fs::remove_file(dir.log());
            Some(GnsTrainer::new(&gpu, gns, a.batch(), a.seed))
        }
        None => {
            let t = GnsTrainer::load(&gpu, &ckpt, None)?;
            trim_log(&dir.log(), t.iteration)?;
            eprintln!("resuming {} at iteration {}", ckpt.display(), t.iteration);
            if !a.gns.given().is_empty() {
                eprintln!(
                    "{}: the checkpoint's network and schedule are kept",
                    a.gns.given().join(", ")
                );
            }
            Some(t)
        }
    };
    let load = |b: &[u8]| GnsTrainer::from_checkpoint_bytes(&gpu, b, &ckpt, None);
    let mut trainer = dir.share(&asked, mine, load)?;
    let s = &mut trainer.schedule;
    if !resume {
        s.start = a.gns.lr.unwrap_or(s.start);
        s.end = a.gns.lr_final.unwrap_or(s.end.min(s.start));
        s.steps = a.gns.lr_decay_steps.unwrap_or(s.steps);
        s.check()
            .map_err(|e| format!("--lr, --lr-final, --lr-decay-steps: {e}"))?;
    }
    if let Some(k) = a.pushforward
        && k != trainer.pushforward
    {
        eprintln!(
            "pushforward steps before each window: {k} (was {})",
            trainer.pushforward
        );
        trainer.pushforward = k;
    }
    eprintln!(
        "training gns {} → {} iterations, batch {}, {} scenes / {total} windows ({} validation \
         scenes), network {}",
        trainer.iteration,
        a.iterations,
        trainer.batch,
        train.len(),
        valid.len(),
        trainer.gns.config.to_json()
    );
    drive(&gpu, &mut trainer, &train, &valid, &dir, &a)
}
