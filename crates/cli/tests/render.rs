//! `lf render` and `lf rollout --render` end to end: frames and the animation are written
//! where asked, at the size asked, differ where the fluid moved; bad input gets one error
//! line naming the file or flag, and leaves no frames.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use lf_data::{BOUNDARY_TOPIC, FLUID_TOPIC, RolloutWriter};

fn workspace(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel)
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lf-cli-render-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn lf(args: &[&str]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lf"));
    cmd.args(args);
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        cmd.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    }
    cmd.output().expect("running lf")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A rollout of a 1 m open box (floor and four walls, normals inwards) and a 6×6×6 block
/// of particles that moves 0.1 m in x each frame; `fluid: false` writes the boundary only.
fn write_rollout(path: &Path, frames: usize, fluid: bool) {
    let settings = BTreeMap::from([("particle_radius".to_string(), "0.03".to_string())]);
    let mut w = RolloutWriter::create(path, settings).unwrap();
    let (mut b, mut n) = (Vec::new(), Vec::new());
    for i in 0..=20 {
        for j in 0..=20 {
            let (u, v) = (i as f32 / 20.0, j as f32 / 20.0);
            b.extend([
                [u - 0.5, 0.0, v - 0.5],
                [-0.5, u, v - 0.5],
                [u - 0.5, v, -0.5],
            ]);
            n.extend([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]);
            b.extend([[0.5, u, v - 0.5], [u - 0.5, v, 0.5]]);
            n.extend([[-1.0f32, 0.0, 0.0], [0.0, 0.0, -1.0]]);
        }
    }
    let col = |a: usize| n.iter().map(|n: &[f32; 3]| n[a]).collect::<Vec<f32>>();
    let (nx, ny, nz) = (col(0), col(1), col(2));
    w.write_frame(
        BOUNDARY_TOPIC,
        0.0,
        &b,
        &[("nx", &nx), ("ny", &ny), ("nz", &nz)],
    )
    .unwrap();
    for f in 0..frames {
        if !fluid {
            break;
        }
        let x: Vec<[f32; 3]> = (0..216)
            .map(|i| {
                let (a, b, c) = ((i % 6) as f32, ((i / 6) % 6) as f32, (i / 36) as f32);
                [
                    -0.3 + 0.06 * a + 0.1 * f as f32,
                    0.05 + 0.06 * b,
                    -0.15 + 0.06 * c,
                ]
            })
            .collect();
        let speed = vec![f as f32; x.len()];
        w.write_frame(FLUID_TOPIC, f as f64 * 0.02, &x, &[("speed", &speed)])
            .unwrap();
    }
    w.finish().unwrap();
}

/// Width and height from a PNG's IHDR.
fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "a PNG signature");
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |i: usize| u32::from_be_bytes(bytes[i..i + 4].try_into().unwrap());
    (be(16), be(20))
}

fn chunk<'a>(bytes: &'a [u8], name: &[u8; 4]) -> Option<&'a [u8]> {
    let at = bytes.windows(4).position(|w| w == name)?;
    Some(&bytes[at + 4..])
}

fn stderr(run: &Output) -> String {
    String::from_utf8_lossy(&run.stderr).into_owned()
}

/// The one `error:` line of a failed run, which must contain every needle.
fn one_error(run: &Output, needles: &[&str]) {
    let err = stderr(run);
    assert!(!run.status.success(), "expected failure; stderr:\n{err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "one error line; stderr:\n{err}");
    for n in needles {
        assert!(lines[0].contains(n), "{n:?} not in {:?}", lines[0]);
    }
}

#[test]
fn render_writes_frames_and_animation() {
    let dir = scratch("frames");
    let rollout = dir.join("r.mcap");
    write_rollout(&rollout, 5, true);
    let (frames, anim) = (dir.join("frames"), dir.join("anim.png"));
    let run = lf(&[
        "render",
        "--rollout",
        s(&rollout),
        "--out",
        s(&frames),
        "--every",
        "2",
        "--apng",
        s(&anim),
        "--width",
        "96",
        "--height",
        "60",
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    let mut names: Vec<String> = std::fs::read_dir(&frames)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(
        names,
        ["frame_00000.png", "frame_00002.png", "frame_00004.png"]
    );
    let read = |n: &str| std::fs::read(frames.join(n)).unwrap();
    let (f0, f2) = (read("frame_00000.png"), read("frame_00002.png"));
    assert_eq!(png_size(&f0), (96, 60));
    assert_ne!(f0, f2, "the fluid moved, the frame changed");
    let apng = std::fs::read(&anim).unwrap();
    assert_eq!(png_size(&apng), (96, 60));
    let actl = chunk(&apng, b"acTL").expect("an animation control chunk");
    assert_eq!(
        u32::from_be_bytes(actl[..4].try_into().unwrap()),
        3,
        "frames"
    );
    // fcTL: sequence, width, height, x, y, then the delay: 2 frames of 0.02 s.
    let fctl = chunk(&apng, b"fcTL").unwrap();
    let delay = (
        u16::from_be_bytes(fctl[20..22].try_into().unwrap()),
        u16::from_be_bytes(fctl[22..24].try_into().unwrap()),
    );
    assert_eq!(delay, (40, 1000));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn render_refuses_bad_input_by_name() {
    let dir = scratch("bad");
    let frames = dir.join("frames");
    let text = dir.join("notes.txt");
    std::fs::write(&text, "not a rollout\n").unwrap();
    let run = lf(&["render", "--rollout", s(&text), "--out", s(&frames)]);
    one_error(&run, &[s(&text), "not an MCAP file"]);

    let walls = dir.join("walls.mcap");
    write_rollout(&walls, 0, false);
    let run = lf(&["render", "--rollout", s(&walls), "--out", s(&frames)]);
    one_error(&run, &[s(&walls), "/fluid"]);

    let missing = dir.join("missing.mcap");
    let run = lf(&["render", "--rollout", s(&missing), "--out", s(&frames)]);
    one_error(&run, &[s(&missing)]);
    assert!(!frames.exists(), "a refused run creates nothing");

    let ok = dir.join("r.mcap");
    write_rollout(&ok, 1, true);
    for (flag, value) in [
        ("--width", "0"),
        ("--height", "-3"),
        ("--every", "0"),
        ("--fov", "180"),
        ("--eye", "1,2"),
        ("--speed-max", "0"),
    ] {
        let arg = format!("{flag}={value}");
        let run = lf(&["render", "--rollout", s(&ok), "--out", s(&frames), &arg]);
        one_error(&run, &[flag]);
    }
    let run = lf(&[
        "render",
        "--rollout",
        s(&ok),
        "--out",
        s(&frames),
        "--eye",
        "0,0.5,0",
        "--target",
        "0,0.5,0",
    ]);
    one_error(&run, &["--eye", "target"]);
    assert!(
        std::fs::read_dir(&frames).map_or(true, |mut d| d.next().is_none()),
        "no frames from a refused run"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `lf rollout --render`: every written frame drawn in the same run.
#[test]
fn rollout_renders_each_frame() {
    let dir = scratch("rollout");
    let frames = dir.join("frames");
    let out = dir.join("r.mcap");
    let scene = workspace("assets/scenes/example_small.json");
    let run = lf(&[
        "rollout",
        "--scene",
        s(&scene),
        "--frames",
        "2",
        "--out",
        s(&out),
        "--render",
        s(&frames),
        "--width",
        "80",
        "--height",
        "50",
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    assert!(out.exists());
    for k in 0..=2 {
        let png = std::fs::read(frames.join(format!("frame_{k:05}.png"))).unwrap();
        assert_eq!(png_size(&png), (80, 50));
    }
    assert!(stderr(&run).contains("rendered 3 frames of 80×50"));
    std::fs::remove_dir_all(&dir).unwrap();
}
