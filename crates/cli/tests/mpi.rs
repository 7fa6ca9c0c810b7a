//! Data-parallel `lf train` under Open MPI's mpirun on localhost (docs/cluster.md,
//! "Data-parallel training"): 2 ranks give the bytes of 1 rank, a run whose rank 1 is
//! killed resumes to the bytes of an uninterrupted one, ranks that disagree on the data or
//! the flags are refused with one error naming the rank and the file or field, nothing
//! written, and GNS on 2 ranks gives the plain process's bytes. (DMCF's split, the same
//! code as GNS's, is checked in one process by `crates/train/tests/parallel.rs`: a DMCF
//! iteration takes over a minute here.)
//!
//! Those need `--features mpi` and `mpirun` (Debian: openmpi-bin, libopenmpi-dev) and are
//! ignored: `cargo test -p lf-cli --features mpi --test mpi -- --ignored`. Without the
//! feature, the one test here checks that a launch of several ranks is refused.

/// Without the feature, `lf train` started as one of several ranks (the launcher's
/// variables) refuses before it reads or writes anything.
#[cfg(not(feature = "mpi"))]
#[test]
fn a_build_without_mpi_refuses_to_be_one_of_several_ranks() {
    let dir = std::env::temp_dir().join(format!("lf-mpi-off-{}", std::process::id()));
    let out = dir.join("out");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_lf"))
        .args(["train", "--data", "no-such-data", "--out"])
        .arg(&out)
        .env("OMPI_COMM_WORLD_SIZE", "2")
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(
        lines[0].contains("one of 2 MPI ranks") && lines[0].contains("--features mpi"),
        "{err}"
    );
    assert!(!dir.exists(), "{}", dir.display());
}

#[cfg(feature = "mpi")]
mod with_mpi {

    use std::path::{Path, PathBuf};
    use std::process::{Command, Output};
    use std::time::{Duration, Instant};

    thread_local! {
        /// This test's copy of `lf` (each test runs on its own thread).
        static BIN: std::cell::RefCell<PathBuf> = std::cell::RefCell::default();
    }

    /// The `lf` this test built, copied into the test's scratch directory by [`scratch`]:
    /// other builds into the same target directory (without the feature) may replace
    /// `CARGO_BIN_EXE_lf` while the test runs.
    fn lf() -> PathBuf {
        BIN.with(|b| b.borrow().clone())
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("lf-mpi-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let bin = dir.join("lf");
        std::fs::copy(env!("CARGO_BIN_EXE_lf"), &bin).unwrap();
        BIN.with(|b| *b.borrow_mut() = bin);
        dir
    }

    fn env(cmd: &mut Command) -> &mut Command {
        if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
            cmd.env("XDG_RUNTIME_DIR", std::env::temp_dir());
        }
        cmd
    }

    fn ok(run: Output) -> String {
        let err = String::from_utf8_lossy(&run.stderr).into_owned();
        assert!(run.status.success(), "failed:\n{err}");
        err
    }

    /// Three small scenes (two train, one valid) of 0.2 s, as the training test's.
    fn dataset(dir: &Path) -> PathBuf {
        let data = dir.join("data");
        let mut cmd = Command::new(lf());
        cmd.args(["generate", "--out", data.to_str().unwrap()]);
        cmd.args(["--scenes", "3", "--seconds", "0.2", "--validation", "1"]);
        cmd.args(["--container-x", "0.6,0.8", "--container-y", "0.6,0.8"]);
        cmd.args(["--container-z", "0.6,0.8", "--bodies", "1,1"]);
        cmd.args(["--scale", "0.5,0.6", "--shapes", "cube"]);
        ok(env(&mut cmd).output().unwrap());
        data
    }

    /// `lf train`'s arguments: batch 3 (rank 1 of 2 pads), input noise (the ranks must skip
    /// each other's draws exactly), a checkpoint every 2 iterations.
    fn train_args(data: &Path, out: &Path, iterations: u32) -> Vec<String> {
        let it = iterations.to_string();
        [
            "train",
            "--data",
            data.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--preset",
            "tiny",
            "--iterations",
            &it,
            "--batch",
            "3",
            "--seed",
            "5",
            "--noise-position",
            "0.0003",
            "--checkpoint-every",
            "2",
            "--validate-every",
            "100",
            "--valid-stride",
            "4",
            "--valid-frames",
            "0",
        ]
        .map(String::from)
        .to_vec()
    }

    fn mpirun(ranks: usize) -> Command {
        let mut cmd = Command::new("mpirun");
        cmd.args(["--allow-run-as-root", "--oversubscribe", "-n"]);
        cmd.arg(ranks.to_string());
        env(&mut cmd);
        cmd
    }

    fn train(ranks: usize, data: &Path, out: &Path, iterations: u32) -> Output {
        let mut cmd = mpirun(ranks);
        cmd.arg(lf()).args(train_args(data, out, iterations));
        cmd.output().unwrap()
    }

    fn read(p: &Path) -> Vec<u8> {
        std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
    }

    /// The log's records without their wall times.
    fn losses(out: &Path) -> Vec<(u64, f64)> {
        std::fs::read_to_string(out.join("metrics.jsonl"))
            .unwrap()
            .lines()
            .map(|l| {
                let v: serde_json::Value = serde_json::from_str(l).unwrap();
                (
                    v["iteration"].as_u64().unwrap(),
                    v["loss"].as_f64().unwrap(),
                )
            })
            .collect()
    }

    /// The PID of rank `rank` among `mpirun`'s children (Open MPI starts local ranks as its
    /// own children, each with OMPI_COMM_WORLD_RANK in its environment).
    fn rank_pid(mpirun: u32, rank: usize) -> Option<u32> {
        let want = format!("OMPI_COMM_WORLD_RANK={rank}");
        std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
            let pid: u32 = e.file_name().to_str()?.parse().ok()?;
            let stat = std::fs::read_to_string(e.path().join("stat")).ok()?;
            // Field 4 (after the parenthesised command name) is the parent's PID.
            let ppid: u32 = stat
                .rsplit_once(')')?
                .1
                .split_whitespace()
                .nth(1)?
                .parse()
                .ok()?;
            let environ = std::fs::read(e.path().join("environ")).ok()?;
            let has = environ.split(|&b| b == 0).any(|v| v == want.as_bytes());
            (ppid == mpirun && has).then_some(pid)
        })
    }

    #[test]
    #[ignore = "needs mpirun (openmpi-bin) and --features mpi"]
    fn two_ranks_match_one_and_a_killed_run_resumes_to_the_same_bytes() {
        let dir = scratch("match");
        let data = dataset(&dir);
        let (one, two) = (dir.join("one"), dir.join("two"));
        ok(train(1, &data, &one, 6));
        let err = ok(train(2, &data, &two, 6));
        assert!(
            err.contains("rank 0 of 2: adapter") && err.contains("rank 1 of 2: adapter"),
            "{err}"
        );
        for f in ["model.safetensors", "checkpoint.safetensors"] {
            assert!(
                read(&one.join(f)) == read(&two.join(f)),
                "{f}: 1 and 2 ranks differ"
            );
        }
        assert_eq!(losses(&one), losses(&two));
        // The log of a split run names its ranks and times its communication.
        let last: serde_json::Value = serde_json::from_str(
            std::fs::read_to_string(two.join("metrics.jsonl"))
                .unwrap()
                .lines()
                .last()
                .unwrap(),
        )
        .unwrap();
        assert_eq!(last["ranks"].as_u64(), Some(2), "{last}");
        let (step, comm) = (
            last["step_seconds"].as_f64().unwrap(),
            last["comm_seconds"].as_f64().unwrap(),
        );
        assert!(comm > 0.0 && comm < step, "{last}");

        // Kill rank 1 once the checkpoint of iteration 2 is written: mpirun ends the job; the
        // same command resumes from that checkpoint and ends with the uninterrupted bytes.
        let killed = dir.join("killed");
        let mut cmd = mpirun(2);
        cmd.arg(lf()).args(train_args(&data, &killed, 6));
        cmd.stdout(std::process::Stdio::null());
        cmd.stderr(std::process::Stdio::null());
        let mut job = cmd.spawn().unwrap();
        let t = Instant::now();
        let ckpt = killed.join("checkpoint.safetensors");
        while !ckpt.exists() {
            assert!(t.elapsed() < Duration::from_secs(300), "no checkpoint");
            assert!(
                job.try_wait().unwrap().is_none(),
                "the job ended before its checkpoint"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        let pid = rank_pid(job.id(), 1).expect("rank 1 among mpirun's children");
        let kill = Command::new("kill").args(["-9", &pid.to_string()]).status();
        assert!(kill.unwrap().success());
        let status = job.wait().unwrap();
        assert!(
            !status.success(),
            "mpirun did not fail when rank 1 was killed"
        );
        assert!(
            !killed.join("model.safetensors").exists(),
            "the killed run finished first"
        );
        let err = ok(train(2, &data, &killed, 6));
        assert!(err.contains("resuming"), "{err}");
        for f in ["model.safetensors", "checkpoint.safetensors"] {
            assert!(
                read(&killed.join(f)) == read(&two.join(f)),
                "{f}: resumed run differs"
            );
        }
        assert_eq!(losses(&killed), losses(&two));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    #[ignore = "needs mpirun (openmpi-bin) and --features mpi"]
    fn ranks_that_disagree_on_the_data_are_refused_naming_the_rank_and_file() {
        let dir = scratch("disagree");
        let data = dataset(&dir);
        // Rank 1's copy of the dataset lacks rank 0's second training scene.
        let other = dir.join("other");
        std::fs::create_dir_all(other.join("train")).unwrap();
        let mut scenes: Vec<PathBuf> = std::fs::read_dir(data.join("train"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        scenes.sort();
        assert_eq!(scenes.len(), 2, "{scenes:?}");
        let first = scenes[0].file_name().unwrap();
        std::fs::copy(&scenes[0], other.join("train").join(first)).unwrap();
        let out = dir.join("out");
        let mut cmd = mpirun(1);
        cmd.arg(lf()).args(train_args(&data, &out, 2));
        cmd.args([":", "-n", "1"]).arg(lf());
        cmd.args(train_args(&other, &out, 2));
        let run = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success(), "{err}");
        let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
        assert_eq!(lines.len(), 1, "{err}");
        let missing = scenes[1].display().to_string();
        assert!(
            lines[0].contains("rank 1 has 1 training scenes, rank 0 has 2")
                && lines[0].contains(&missing),
            "{err}"
        );
        // Refused before the first step: no checkpoint, model or log line.
        for f in ["checkpoint.safetensors", "model.safetensors"] {
            assert!(!out.join(f).exists(), "{f} written");
        }
        let log = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap_or_default();
        assert!(log.is_empty(), "{log}");

        // Ranks that ask for other batches: one error naming the flag's field.
        let asked = dir.join("asked");
        let mut other_batch = train_args(&data, &asked, 2);
        let at = other_batch.iter().position(|a| a == "--batch").unwrap();
        other_batch[at + 1] = "4".into();
        let mut cmd = mpirun(1);
        cmd.arg(lf()).args(train_args(&data, &asked, 2));
        cmd.args([":", "-n", "1"]).arg(lf()).args(other_batch);
        let run = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
        assert!(!run.status.success(), "{err}");
        assert_eq!(lines.len(), 1, "{err}");
        assert!(
            lines[0].contains("`batch`: 3 on rank 0, 4 on rank 1"),
            "{err}"
        );
        assert!(!asked.join("checkpoint.safetensors").exists());

        let _ = std::fs::remove_dir_all(&dir);
    }

    /// GNS sums its per-sample gradients in batch order in both paths, so 2 ranks give
    /// the plain process's bytes (its noise on: the ranks skip each other's draws).
    #[test]
    #[ignore = "needs mpirun (openmpi-bin) and --features mpi"]
    fn gns_on_two_ranks_gives_the_plain_process_bytes() {
        let dir = scratch("gns");
        let data = dataset(&dir);
        let args = |out: &Path| -> Vec<String> {
            let mut a = train_args(&data, out, 4);
            let at = a.iter().position(|x| x == "--noise-position").unwrap();
            a.drain(at..at + 2);
            a.extend(["--arch".into(), "gns".into()]);
            a
        };
        let (plain, two) = (dir.join("plain"), dir.join("two"));
        let mut cmd = Command::new(lf());
        ok(env(&mut cmd).args(args(&plain)).output().unwrap());
        let mut cmd = mpirun(2);
        ok(cmd.arg(lf()).args(args(&two)).output().unwrap());
        for f in ["model.safetensors", "checkpoint.safetensors"] {
            assert!(
                read(&plain.join(f)) == read(&two.join(f)),
                "{f}: plain and 2 ranks differ"
            );
        }
        assert_eq!(losses(&plain), losses(&two));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
