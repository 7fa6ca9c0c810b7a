//! Data-parallel training (docs/cluster.md, "Data-parallel training"): the ranks of a
//! run (an MPI communicator in `lf train --features mpi`; this crate needs no MPI), the
//! communication time of a step, and the start's check that every rank trains the same
//! model on the same data.
//!
//! Every rank draws the whole batch with the same generator, computes the gradient of
//! its own samples (sample `b` is rank `b mod K`'s), each alone, and the ranks gather the
//! per-sample gradients; every rank then sums them in batch order and takes the same Adam
//! step. The float additions are therefore the same for any K, so K ranks give the bytes
//! of one rank in this mode (not those of the plain path, which accumulates the samples'
//! layer terms on the GPU in another order: they differ by rounding).

use std::cell::Cell;
use std::time::Instant;

use sha2::{Digest, Sha256};

use crate::TrainError;
use crate::dataset::Scene;

/// The ranks of a data-parallel run, as seen from one of them. Every call is collective:
/// every rank makes it, in the same order, with the same lengths.
pub trait Collective {
    fn rank(&self) -> usize;
    fn size(&self) -> usize;
    /// This rank's number among those on its machine (the GPU it opens).
    fn local_rank(&self) -> usize {
        self.rank()
    }
    /// `mine` of every rank (each the same length), concatenated in rank order.
    fn all_gather_f32(&self, mine: &[f32]) -> Vec<f32>;
    /// The same for bytes.
    fn all_gather_bytes(&self, mine: &[u8]) -> Vec<u8>;
    /// Rank 0's `bytes` on every rank (the others' are replaced).
    fn broadcast(&self, bytes: &mut Vec<u8>);
}

/// A group that counts the seconds spent in its calls: the communication share of a step.
pub struct Timed<'a> {
    pub inner: &'a dyn Collective,
    pub seconds: Cell<f64>,
}

impl<'a> Timed<'a> {
    pub fn new(inner: &'a dyn Collective) -> Self {
        Self {
            inner,
            seconds: Cell::new(0.0),
        }
    }

    fn time<T>(&self, f: impl FnOnce() -> T) -> T {
        let t = Instant::now();
        let r = f();
        self.seconds
            .set(self.seconds.get() + t.elapsed().as_secs_f64());
        r
    }
}

impl Collective for Timed<'_> {
    fn rank(&self) -> usize {
        self.inner.rank()
    }
    fn size(&self) -> usize {
        self.inner.size()
    }
    fn local_rank(&self) -> usize {
        self.inner.local_rank()
    }
    fn all_gather_f32(&self, mine: &[f32]) -> Vec<f32> {
        self.time(|| self.inner.all_gather_f32(mine))
    }
    fn all_gather_bytes(&self, mine: &[u8]) -> Vec<u8> {
        self.time(|| self.inner.all_gather_bytes(mine))
    }
    fn broadcast(&self, bytes: &mut Vec<u8>) {
        self.time(|| self.inner.broadcast(bytes))
    }
}

/// Every rank's `mine`, in rank order (lengths may differ).
pub fn gather_strings(group: &dyn Collective, mine: &str) -> Vec<String> {
    let lens = group.all_gather_bytes(&(mine.len() as u64).to_le_bytes());
    let lens: Vec<usize> = lens
        .chunks_exact(8)
        .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes")) as usize)
        .collect();
    let width = lens.iter().copied().max().unwrap_or(0);
    let mut padded = mine.as_bytes().to_vec();
    padded.resize(width, 0);
    let all = group.all_gather_bytes(&padded);
    lens.iter()
        .enumerate()
        .map(|(r, &n)| String::from_utf8_lossy(&all[r * width..r * width + n]).into_owned())
        .collect()
}

/// The SHA-256 of `bytes`, in hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// A training scene's digest: the frames and boundary the trainer reads, not the file's
/// bytes (so a copy with other MCAP chunking still agrees).
fn scene_digest(s: &Scene) -> String {
    let mut h = Sha256::new();
    for frames in [&s.positions, &s.velocities] {
        h.update((frames.len() as u64).to_le_bytes());
        for f in frames.iter() {
            h.update(bytemuck::cast_slice::<[f32; 3], u8>(f));
        }
    }
    h.update(bytemuck::cast_slice::<[f32; 3], u8>(&s.box_positions));
    h.update(bytemuck::cast_slice::<[f32; 3], u8>(&s.box_normals));
    h.finalize()[..8]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Refuses, on every rank with the same words, a run whose ranks disagree: on `settings`
/// (the model, its weights and the run's settings, as a JSON object) or on the training
/// scenes. The first rank that differs from rank 0 is named with the field or the scene
/// file (and both ranks' paths).
pub fn agree(
    group: &dyn Collective,
    settings: &serde_json::Value,
    scenes: &[Scene],
) -> Result<(), TrainError> {
    let mine = serde_json::json!({
        "settings": settings,
        "scenes": scenes.iter().map(|s| {
            serde_json::json!([s.path.display().to_string(), scene_digest(s)])
        }).collect::<Vec<_>>(),
    });
    let all: Vec<serde_json::Value> = gather_strings(group, &mine.to_string())
        .iter()
        .map(|s| serde_json::from_str(s).expect("a rank's own JSON"))
        .collect();
    let root = &all[0];
    for (r, other) in all.iter().enumerate().skip(1) {
        if let Some(words) = differ(root, other, r) {
            return Err(TrainError::Ranks(words));
        }
    }
    Ok(())
}

/// How rank `r`'s description differs from rank 0's, in words (None: they agree).
fn differ(root: &serde_json::Value, other: &serde_json::Value, r: usize) -> Option<String> {
    let (a, b) = (&root["settings"], &other["settings"]);
    if a != b {
        let field = a
            .as_object()
            .into_iter()
            .flatten()
            .find(|(k, v)| b.get(k.as_str()) != Some(v))
            .map(|(k, v)| format!("`{k}`: {v} on rank 0, {} on rank {r}", b[k.as_str()]))
            .unwrap_or_else(|| "their settings".into());
        return Some(format!(
            "rank {r} disagrees with rank 0 on the model or the run: {field}; \
             run every rank with the same flags and run directory"
        ));
    }
    let empty = Vec::new();
    let sa = root["scenes"].as_array().unwrap_or(&empty);
    let sb = other["scenes"].as_array().unwrap_or(&empty);
    let name = |s: &serde_json::Value| {
        format!(
            "{} (digest {})",
            s[0].as_str().unwrap_or("?"),
            s[1].as_str().unwrap_or("?")
        )
    };
    for (i, (x, y)) in sa.iter().zip(sb).enumerate() {
        if x[1] != y[1] {
            return Some(format!(
                "rank {r} disagrees with rank 0 on training scene {} of {}: rank {r} reads {}, \
                 rank 0 reads {}; give every rank the same --data",
                i + 1,
                sa.len(),
                name(y),
                name(x)
            ));
        }
    }
    if sa.len() != sb.len() {
        let (longer, who) = if sa.len() > sb.len() {
            (sa, 0)
        } else {
            (sb, r)
        };
        return Some(format!(
            "rank {r} has {} training scenes, rank 0 has {}: the first only rank {who} reads is {}; \
             give every rank the same --data",
            sb.len(),
            sa.len(),
            name(&longer[sa.len().min(sb.len())])
        ));
    }
    None
}

/// Refuses, on every rank, weights that have drifted apart after an optimiser step (ranks
/// on adapters that round differently): `state` is the rank's checkpoint bytes.
pub fn check_same_state(
    group: &dyn Collective,
    state: &[u8],
    adapter: &str,
    iteration: u64,
) -> Result<(), TrainError> {
    let mine = format!("{} {adapter}", sha256_hex(state));
    let all = gather_strings(group, &mine);
    let digest = |s: &str| s.split(' ').next().unwrap_or("").to_string();
    for (r, s) in all.iter().enumerate().skip(1) {
        if digest(s) != digest(&all[0]) {
            let on = |s: &str| s.split_once(' ').map_or("", |x| x.1).to_string();
            return Err(TrainError::Ranks(format!(
                "after iteration {iteration} rank {r}'s weights and optimiser state differ from \
                 rank 0's (rank 0 on {}, rank {r} on {}): ranks must run on adapters that \
                 round alike (the same kind of GPU, or all software)",
                on(&all[0]),
                on(s)
            )));
        }
    }
    Ok(())
}

/// One rank, for tests and for the 1-rank case of the data-parallel path.
pub struct Single;

impl Collective for Single {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn all_gather_f32(&self, mine: &[f32]) -> Vec<f32> {
        mine.to_vec()
    }
    fn all_gather_bytes(&self, mine: &[u8]) -> Vec<u8> {
        mine.to_vec()
    }
    fn broadcast(&self, _: &mut Vec<u8>) {}
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn scene(path: &str, x: f32) -> Scene {
        Scene {
            path: PathBuf::from(path),
            positions: vec![vec![[x, 0.0, 0.0]]; 3],
            velocities: vec![vec![[0.0; 3]]; 3],
            box_positions: vec![[0.0; 3]],
            box_normals: vec![[0.0, 1.0, 0.0]],
        }
    }

    fn describe(settings: serde_json::Value, scenes: &[Scene]) -> serde_json::Value {
        serde_json::json!({
            "settings": settings,
            "scenes": scenes.iter().map(|s| {
                serde_json::json!([s.path.display().to_string(), scene_digest(s)])
            }).collect::<Vec<_>>(),
        })
    }

    #[test]
    fn names_the_field_and_the_scene_that_differ() {
        let s = serde_json::json!({"batch": 4, "seed": 0});
        let a = describe(s.clone(), &[scene("d/a.mcap", 0.0), scene("d/b.mcap", 1.0)]);
        assert_eq!(differ(&a, &a, 1), None);
        let b = describe(
            serde_json::json!({"batch": 2, "seed": 0}),
            &[scene("d/a.mcap", 0.0)],
        );
        let words = differ(&a, &b, 1).unwrap();
        assert!(
            words.contains("`batch`: 4 on rank 0, 2 on rank 1"),
            "{words}"
        );
        let c = describe(s.clone(), &[scene("d/a.mcap", 0.0), scene("e/b.mcap", 2.0)]);
        let words = differ(&a, &c, 3).unwrap();
        assert!(
            words.contains("scene 2 of 2: rank 3 reads e/b.mcap") && words.contains("d/b.mcap"),
            "{words}"
        );
        let d = describe(s, &[scene("d/a.mcap", 0.0)]);
        let words = differ(&a, &d, 1).unwrap();
        assert!(
            words.contains("rank 1 has 1 training scenes, rank 0 has 2")
                && words.contains("d/b.mcap"),
            "{words}"
        );
    }

    /// Two ranks seen from rank 0: the other's bytes are those its description gives.
    struct Pair {
        other: String,
        calls: Cell<usize>,
    }

    impl Collective for Pair {
        fn rank(&self) -> usize {
            0
        }
        fn size(&self) -> usize {
            2
        }
        fn all_gather_f32(&self, _: &[f32]) -> Vec<f32> {
            unreachable!()
        }
        fn all_gather_bytes(&self, mine: &[u8]) -> Vec<u8> {
            // `gather_strings`: first the lengths, then the strings padded to the longest.
            let call = self.calls.replace(self.calls.get() + 1);
            let theirs = if call % 2 == 0 {
                (self.other.len() as u64).to_le_bytes().to_vec()
            } else {
                let mut b = self.other.as_bytes().to_vec();
                b.resize(mine.len(), 0);
                b
            };
            [mine, &theirs].concat()
        }
        fn broadcast(&self, _: &mut Vec<u8>) {}
    }

    #[test]
    fn ranks_exchange_descriptions_and_refuse_a_difference() {
        let scenes = [scene("d/a.mcap", 0.0)];
        let settings = serde_json::json!({"batch": 1});
        let same = Pair {
            other: describe(settings.clone(), &scenes).to_string(),
            calls: Cell::new(0),
        };
        agree(&same, &settings, &scenes).unwrap();
        let moved = Pair {
            other: describe(settings.clone(), &[scene("e/a.mcap", 0.5)]).to_string(),
            calls: Cell::new(0),
        };
        let e = agree(&moved, &settings, &scenes).unwrap_err().to_string();
        assert!(
            e.contains("rank 1 reads e/a.mcap") && e.contains("rank 0 reads d/a.mcap"),
            "{e}"
        );
        let drifted = Pair {
            other: format!("{} software", sha256_hex(b"other")),
            calls: Cell::new(0),
        };
        let e = check_same_state(&drifted, b"state", "gpu", 3)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("after iteration 3 rank 1") && e.contains("rank 1 on software"),
            "{e}"
        );
    }
}
