//! `lf train` under `mpirun -n K` or `srun`: the ranks of a data-parallel run
//! (docs/cluster.md, "Data-parallel training"). Built with `--features mpi`, the ranks are
//! MPI's world (Open MPI through the `mpi` crate) and each batch is split over them
//! (`lf_train::parallel`); without the feature a launch of several ranks is refused, since
//! each would train alone into the same directory.
//!
//! Errors: one every rank reaches at the same point (ranks that disagree, a non-finite
//! loss) is printed by rank 0 alone and every rank exits 1; any other is printed with its
//! rank and aborts the job (MPI_Abort), so no rank waits forever on a dead one.

use std::rc::Rc;

use lf_train::parallel::Collective;

use crate::CliResult;

/// The ranks of this process's run, if an MPI launcher started it.
pub type Group = Option<Rc<dyn Collective>>;

/// The world size an MPI launcher announces (Open MPI's mpirun, MPICH's hydra or Slurm's
/// PMI2, Slurm's PMIx with the step's task count), or None when none started this process.
fn launched() -> Option<usize> {
    let var = |k: &str| std::env::var(k).ok();
    let size = var("OMPI_COMM_WORLD_SIZE").or_else(|| var("PMI_SIZE"));
    let size = match size {
        Some(s) => s,
        None => {
            var("PMIX_RANK")?;
            var("SLURM_STEP_NUM_TASKS").unwrap_or_else(|| "1".into())
        }
    };
    Some(size.trim().parse().unwrap_or(1))
}

/// Runs `body` with the ranks of this process (None: no launcher, the plain path).
pub fn run(body: impl FnOnce(Group) -> CliResult) -> CliResult {
    match launched() {
        None => body(None),
        Some(size) => with_mpi(size, body),
    }
}

#[cfg(not(feature = "mpi"))]
fn with_mpi(size: usize, body: impl FnOnce(Group) -> CliResult) -> CliResult {
    if size > 1 {
        return Err(format!(
            "started as one of {size} MPI ranks, but this lf was built without MPI: each rank \
             would train alone into the same --out; build with `cargo build --release -p \
             lf-cli --features mpi` (docs/cluster.md)"
        )
        .into());
    }
    body(None)
}

#[cfg(feature = "mpi")]
fn with_mpi(_size: usize, body: impl FnOnce(Group) -> CliResult) -> CliResult {
    use mpi::traits::Communicator;
    let Some(universe) = mpi::initialize() else {
        return Err("MPI was initialised twice".into());
    };
    let world = universe.world();
    // The node's own ranks, numbered from 0: rank r of a node opens its GPU r mod count.
    let local = world.split_shared(world.rank()).rank() as usize;
    let group = Rc::new(Mpi { world, local });
    let result = body(Some(group.clone()));
    let Err(e) = result else {
        return Ok(());
    };
    let (rank, size) = (group.rank(), group.size());
    let agreed = e.downcast_ref::<lf_train::TrainError>().is_some_and(|t| {
        matches!(
            t,
            lf_train::TrainError::Ranks(_) | lf_train::TrainError::NonFinite { .. }
        )
    });
    if size == 1 {
        return Err(e);
    }
    if !agreed {
        say(&format!("error: rank {rank} of {size}: {e}"));
        group.world.abort(1);
    }
    // Every rank holds the same error: rank 0 says it, then all leave together (the
    // barrier keeps mpirun from killing rank 0 before it has printed).
    if rank == 0 {
        say(&format!("error: {e}"));
    }
    mpi::traits::CommunicatorCollectives::barrier(&group.world);
    drop(group);
    drop(universe);
    std::process::exit(1);
}

#[cfg(feature = "mpi")]
struct Mpi {
    world: mpi::topology::SimpleCommunicator,
    local: usize,
}

#[cfg(feature = "mpi")]
impl Collective for Mpi {
    fn rank(&self) -> usize {
        use mpi::traits::Communicator;
        self.world.rank() as usize
    }

    fn size(&self) -> usize {
        use mpi::traits::Communicator;
        self.world.size() as usize
    }

    fn local_rank(&self) -> usize {
        self.local
    }

    fn all_gather_f32(&self, mine: &[f32]) -> Vec<f32> {
        use mpi::traits::CommunicatorCollectives;
        let mut all = vec![0.0f32; mine.len() * self.size()];
        self.world.all_gather_into(mine, &mut all[..]);
        all
    }

    fn all_gather_bytes(&self, mine: &[u8]) -> Vec<u8> {
        use mpi::traits::CommunicatorCollectives;
        let mut all = vec![0u8; mine.len() * self.size()];
        self.world.all_gather_into(mine, &mut all[..]);
        all
    }

    fn broadcast(&self, bytes: &mut Vec<u8>) {
        use mpi::traits::{Communicator, Root};
        let root = self.world.process_at_rank(0);
        let mut len = bytes.len() as u64;
        root.broadcast_into(&mut len);
        bytes.resize(len as usize, 0);
        root.broadcast_into(&mut bytes[..]);
    }
}

/// The adapter of this rank: `--adapter`'s choice, and on a node with several of its best
/// kind, the (node-local rank mod count)-th. Prints it with the rank.
pub fn open_gpu(adapter: Option<&str>, group: Option<&dyn Collective>) -> CliResult<lf_gpu::Gpu> {
    let Some(g) = group else {
        return crate::open_gpu(adapter);
    };
    let gpu = lf_gpu::Gpu::new_nth(&lf_gpu::AdapterChoice::resolve(adapter), g.local_rank())?;
    say(&format!(
        "rank {} of {}: adapter {}",
        g.rank(),
        g.size(),
        gpu.describe()
    ));
    Ok(gpu)
}

/// `line` on stderr in one write, so that the ranks' lines do not interleave in mpirun's
/// output (`eprintln!` writes a line in pieces).
fn say(line: &str) {
    let _ = std::io::Write::write_all(&mut std::io::stderr(), format!("{line}\n").as_bytes());
}
