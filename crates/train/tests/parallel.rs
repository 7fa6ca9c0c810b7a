//! The split step of data-parallel training (`lf_train::parallel`) without MPI: K ranks as
//! K threads, each with its own trainer on the same adapter, exchanging through shared
//! memory. 1, 2 and 3 ranks must take the same steps bit for bit: CConv's, and GNS's and
//! DMCF's (whose split steps also equal their plain ones); the MPI run of
//! `crates/cli/tests/mpi.rs` checks the same across processes.

mod common;

use std::sync::{Barrier, Mutex};

use common::{gpu, open_box, sample};
use lf_sim::NetworkConfig;
use lf_sim::gns::GnsConfig;
use lf_train::dataset::Scene;
use lf_train::dmcf_trainer::{DmcfTrainer, WindowSchedule};
use lf_train::gns::{GnsTrainer, dataset_statistics};
use lf_train::parallel::{Collective, Single};
use lf_train::run::Learner;
use lf_train::{SplitMix64, Trainer, TrainingNoise, init_dmcf, init_gns, init_weights};

/// What the rank threads share: a slot per rank and a barrier.
struct Shared {
    barrier: Barrier,
    slots: Mutex<Vec<Vec<u8>>>,
}

/// Rank `rank` of `size` threads.
struct Thread<'a> {
    rank: usize,
    size: usize,
    shared: &'a Shared,
}

impl Collective for Thread<'_> {
    fn rank(&self) -> usize {
        self.rank
    }

    fn size(&self) -> usize {
        self.size
    }

    fn all_gather_f32(&self, mine: &[f32]) -> Vec<f32> {
        let all = self.all_gather_bytes(bytemuck::cast_slice(mine));
        all.chunks_exact(4)
            .map(|c| f32::from_ne_bytes(c.try_into().unwrap()))
            .collect()
    }

    fn all_gather_bytes(&self, mine: &[u8]) -> Vec<u8> {
        self.shared.slots.lock().unwrap()[self.rank] = mine.to_vec();
        self.shared.barrier.wait();
        let all = self.shared.slots.lock().unwrap().concat();
        // Every rank has read before any writes the next call's part.
        self.shared.barrier.wait();
        all
    }

    fn broadcast(&self, bytes: &mut Vec<u8>) {
        if self.rank == 0 {
            self.shared.slots.lock().unwrap()[0] = bytes.clone();
        }
        self.shared.barrier.wait();
        if self.rank != 0 {
            *bytes = self.shared.slots.lock().unwrap()[0].clone();
        }
        self.shared.barrier.wait();
    }
}

fn scene(seed: u64) -> Scene {
    let s = sample(4, seed);
    let mut x2 = s.targets[1].clone();
    x2.iter_mut().for_each(|p| p[1] -= 0.01);
    Scene {
        path: format!("synthetic-{seed}").into(),
        positions: vec![s.x0.clone(), s.targets[0].clone(), s.targets[1].clone(), x2],
        velocities: vec![s.v0.clone(); 4],
        box_positions: s.box_positions,
        box_normals: s.box_normals,
    }
}

/// A trainer of batch 3 with input noise: a rank that skipped the others' noise draws
/// wrongly would pick other windows from the second step on.
fn trainer(gpu: &lf_gpu::Gpu) -> Trainer<'_> {
    let config = NetworkConfig {
        layer_channels: vec![4, 8, 8, 3],
        ..NetworkConfig::default()
    };
    let mut t = Trainer::new(gpu, init_weights(&config, 3), 3, 9);
    t.noise = TrainingNoise {
        position: 3e-4,
        velocity: 1e-3,
    };
    t
}

const STEPS: usize = 3;

/// Every rank's (losses, checkpoint bytes) after `steps` split steps on `size` threads,
/// each rank's learner made by `make`.
fn split_run<L: Learner>(
    make: &(dyn Fn() -> L + Sync),
    scenes: &[Scene],
    size: usize,
    steps: usize,
) -> Vec<(Vec<u32>, Vec<u8>)> {
    let shared = Shared {
        barrier: Barrier::new(size),
        slots: Mutex::new(vec![Vec::new(); size]),
    };
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..size)
            .map(|rank| {
                let shared = &shared;
                s.spawn(move || {
                    let group = Thread { rank, size, shared };
                    let mut t = make();
                    let losses = (0..steps)
                        .map(|_| t.step_split(scenes, &group).unwrap().loss.to_bits())
                        .collect();
                    (losses, t.checkpoint_bytes().unwrap())
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

#[test]
fn one_two_and_three_ranks_take_the_same_steps() {
    let gpu = gpu();
    let scenes = [scene(1), scene(2)];
    let mut one = trainer(&gpu);
    let losses: Vec<u32> = (0..STEPS)
        .map(|_| one.step_split(&scenes, &Single).unwrap().loss.to_bits())
        .collect();
    let bytes = one.checkpoint_bytes().unwrap();
    assert_ne!(
        one.weights,
        trainer(&gpu).weights,
        "three steps changed nothing"
    );
    for size in [2, 3] {
        let make = || trainer(&gpu);
        for (rank, (l, b)) in split_run(&make, &scenes, size, STEPS)
            .into_iter()
            .enumerate()
        {
            assert_eq!(l, losses, "{size} ranks, rank {rank}: losses");
            assert!(b == bytes, "{size} ranks, rank {rank}: checkpoint differs");
        }
    }
}

/// A jittered 4³ block falling inside [`common::open_box`], each particle drifting.
fn falling_scene(frames: usize, seed: u64) -> Scene {
    let mut rng = SplitMix64::new(seed);
    let (box_positions, box_normals) = open_box();
    let start: Vec<([f32; 3], [f32; 3])> = (0..64)
        .map(|i| {
            let mut u = |a: f32| rng.uniform_f32(-a, a);
            let (x, y, z) = ((i / 16) as f32, ((i / 4) % 4) as f32, (i % 4) as f32);
            let p = [
                0.2 + 0.05 * x + u(0.005),
                0.15 + 0.05 * y + u(0.005),
                0.2 + 0.05 * z,
            ];
            (p, [u(0.004), u(0.002), u(0.004)])
        })
        .collect();
    let positions: Vec<Vec<[f32; 3]>> = (0..frames)
        .map(|f| {
            let t = f as f32;
            let at = |(x, d): &([f32; 3], [f32; 3])| {
                [
                    x[0] + d[0] * t,
                    x[1] + d[1] * t - 4e-4 * t * t,
                    x[2] + d[2] * t,
                ]
            };
            start.iter().map(at).collect()
        })
        .collect();
    Scene {
        path: format!("falling-{seed}").into(),
        velocities: vec![vec![[0.0; 3]; 64]; frames],
        positions,
        box_positions,
        box_normals,
    }
}

#[test]
fn gns_split_steps_equal_the_plain_ones_for_any_rank_count() {
    let gpu = gpu();
    let scenes = [falling_scene(9, 1), falling_scene(8, 2)];
    let (stats, bounds) = dataset_statistics(&scenes, false).unwrap();
    let mut c = GnsConfig::lagrangebench(0.09, bounds, stats);
    (c.latent, c.blocks, c.history, c.embedding) = (8, 2, 3, 4);
    // Noise on: a rank must skip the others' draws exactly.
    (c.noise_std, c.dt) = (3e-4, 0.02);
    let gns = init_gns(c, 4);
    let make = || GnsTrainer::new(&gpu, gns.clone(), 3, 11);
    let mut plain = make();
    let losses: Vec<u32> = (0..STEPS)
        .map(|_| plain.step(&scenes).unwrap().loss.to_bits())
        .collect();
    let bytes = plain.checkpoint_bytes().unwrap();
    assert!(
        bytes != make().checkpoint_bytes().unwrap(),
        "three steps changed nothing"
    );
    for size in [1, 2, 3] {
        for (rank, (l, b)) in split_run(&make, &scenes, size, STEPS)
            .into_iter()
            .enumerate()
        {
            assert_eq!(l, losses, "{size} ranks, rank {rank}: losses");
            assert!(b == bytes, "{size} ranks, rank {rank}: checkpoint differs");
        }
    }
}

#[test]
fn dmcf_split_steps_equal_the_plain_ones() {
    let gpu = gpu();
    let scenes = [falling_scene(6, 1), falling_scene(6, 2)];
    let init = init_dmcf(4);
    // DMCF's jitter and rotation on (its defaults): each rank draws every sample's.
    let make = || {
        let mut t = DmcfTrainer::new(&gpu, init.clone(), 3, 33).unwrap();
        t.set_schedule_iterations(10);
        t.windows = WindowSchedule {
            short: 2,
            long: 2,
            switch: 100,
            blend: 1,
        };
        t
    };
    let mut plain = make();
    // One step (a DMCF sample costs seconds on lavapipe): every rank draws the whole batch
    // in `DmcfTrainer::draw` anyway; the gather, the padding and the sum's order are what
    // a split step adds.
    let losses = vec![plain.step(&scenes).unwrap().loss.to_bits()];
    let bytes = plain.checkpoint_bytes().unwrap();
    for (rank, (l, b)) in split_run(&make, &scenes, 2, 1).into_iter().enumerate() {
        assert_eq!(l, losses, "rank {rank}: losses");
        assert!(b == bytes, "rank {rank}: checkpoint differs");
    }
}
