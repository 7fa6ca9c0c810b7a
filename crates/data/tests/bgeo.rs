//! The partio BGEO importer: files written here the way partio's `writeBGEO` lays them
//! out read back exactly (plain and gzip), SPlisHSPlasH's own partio export of the shared
//! fixture run decodes to the same frames as its VTK export, and malformed or truncated
//! files fail with the file and the field in the message.

use std::io::Write;
use std::path::PathBuf;

use lf_data::{
    BgeoType, DatasetSource, find_bgeo_series, find_vtk_series, read_bgeo, read_bgeo_frame,
    read_bgeo_series, read_dataset, read_vtk_series, write_dataset,
};

/// SPlisHSPlasH's exports of one run under `../shared` (or `$LF_SHARED`).
const SPLISHSPLASH: &str = "fixtures/formats/splishsplash";

/// A point attribute for the test writer: name, Houdini type, values per point, and the
/// raw 32-bit words of every point.
struct Attr<'a> {
    name: &'a str,
    kind: i32,
    size: u16,
    words: Vec<u32>,
    strings: &'a [&'a str],
}

fn houdini_str(out: &mut Vec<u8>, s: &str) {
    out.extend((s.len() as u16).to_be_bytes());
    out.extend(s.as_bytes());
}

fn definition(out: &mut Vec<u8>, a: &Attr) {
    houdini_str(out, a.name);
    out.extend(a.size.to_be_bytes());
    out.extend(a.kind.to_be_bytes());
    if a.kind == 4 {
        out.extend((a.strings.len() as i32).to_be_bytes());
        for s in a.strings {
            houdini_str(out, s);
        }
    } else {
        for _ in 0..a.size {
            out.extend(0i32.to_be_bytes());
        }
    }
}

/// partio's `writeBGEO`: header, point attribute definitions, points (x y z w=1 and the
/// attributes), no primitives, detail attributes, the 0x00 0xff end marker.
fn write_bgeo(positions: &[[f32; 3]], attrs: &[Attr], detail: &[Attr]) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend(b"Bgeo");
    out.push(b'V');
    let n = positions.len() as i32;
    for v in [5, n, 0, 0, 0, attrs.len() as i32, 0, 0, detail.len() as i32] {
        out.extend(v.to_be_bytes());
    }
    for a in attrs {
        definition(&mut out, a);
    }
    for (i, p) in positions.iter().enumerate() {
        for c in [p[0], p[1], p[2], 1.0] {
            out.extend(c.to_be_bytes());
        }
        for a in attrs {
            let s = a.size as usize;
            for w in &a.words[i * s..(i + 1) * s] {
                out.extend(w.to_be_bytes());
            }
        }
    }
    for a in detail {
        definition(&mut out, a);
    }
    for a in detail {
        for w in &a.words {
            out.extend(w.to_be_bytes());
        }
    }
    out.extend([0x00, 0xff]);
    out
}

fn gzip(bytes: &[u8]) -> Vec<u8> {
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(bytes).unwrap();
    e.finish().unwrap()
}

fn scratch_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("lf-data-bgeo-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn floats(v: &[[f32; 3]]) -> Vec<u32> {
    v.iter().flatten().map(|x| x.to_bits()).collect()
}

/// Three particles written in id order 2, 0, 1, as SPlisHSPlasH may after sorting.
struct Sample {
    x: Vec<[f32; 3]>,
    v: Vec<[f32; 3]>,
    ids: Vec<i32>,
}

fn sample(shift: f32) -> Sample {
    Sample {
        x: vec![
            [0.5 + shift, 1.0, -0.25],
            [-1.5, 2.0 + shift, 3.0e-7],
            [1e3, -0.0, f32::MIN_POSITIVE],
        ],
        v: vec![[0.1, -0.2, 0.3], [4.0, 5.0, -6.0], [0.0, -9.81, shift]],
        ids: vec![2, 0, 1],
    }
}

fn sample_bytes(s: &Sample) -> Vec<u8> {
    let attrs = [
        Attr {
            name: "id",
            kind: 1,
            size: 1,
            words: s.ids.iter().map(|&i| i as u32).collect(),
            strings: &[],
        },
        Attr {
            name: "velocity",
            kind: 5,
            size: 3,
            words: floats(&s.v),
            strings: &[],
        },
        Attr {
            name: "density",
            kind: 0,
            size: 1,
            words: vec![1000f32.to_bits(), 999.5f32.to_bits(), 1001f32.to_bits()],
            strings: &[],
        },
        Attr {
            name: "phase",
            kind: 4,
            size: 1,
            words: vec![1, 0, 1],
            strings: &["water", "oil"],
        },
    ];
    let detail = [Attr {
        name: "frame",
        kind: 1,
        size: 1,
        words: vec![7],
        strings: &[],
    }];
    write_bgeo(&s.x, &attrs, &detail)
}

#[test]
fn partio_layout_reads_back_exactly_plain_and_gzip() {
    let dir = scratch_dir("roundtrip");
    let s = sample(0.0);
    let bytes = sample_bytes(&s);
    for (name, data) in [
        ("plain_3.bgeo", bytes.clone()),
        ("zipped_3.bgeo", gzip(&bytes)),
        ("zipped_3.bgeo.gz", gzip(&bytes)),
    ] {
        let p = dir.join(name);
        std::fs::write(&p, &data).unwrap();
        let points = read_bgeo(&p).unwrap();
        assert_eq!(points.len(), 3, "{name}");
        for (got, want) in points.positions.iter().zip(&s.x) {
            assert_eq!(got[..3], want[..], "{name}");
            assert_eq!(got[3], 1.0, "{name}: w");
        }
        let names: Vec<&str> = points.attributes.iter().map(|a| a.name.as_str()).collect();
        assert_eq!(names, ["id", "velocity", "density", "phase"]);
        let phase = points.attribute("phase").unwrap();
        assert_eq!(phase.kind, BgeoType::IndexedString);
        assert_eq!(phase.strings, ["water", "oil"]);
        assert_eq!(phase.ints(), [1, 0, 1]);
        assert_eq!(points.attribute("density").unwrap().floats()[1], 999.5);
        assert_eq!(points.detail[0].name, "frame");
        assert_eq!(points.detail[0].ints(), [7]);

        // Sorted by id: file order 2, 0, 1 → particles 1, 2, 0.
        let (x, v) = read_bgeo_frame(&p).unwrap();
        let order = [1, 2, 0];
        let bits = |a: &[[f32; 3]]| floats(a);
        let want_x: Vec<[f32; 3]> = order.iter().map(|&i| s.x[i]).collect();
        let want_v: Vec<[f32; 3]> = order.iter().map(|&i| s.v[i]).collect();
        assert_eq!(bits(&x), bits(&want_x), "{name}: bit-identical positions");
        assert_eq!(bits(&v), bits(&want_v), "{name}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_series_sorts_numerically_and_round_trips_through_a_dataset() {
    let dir = scratch_dir("series");
    for k in [1, 2, 10] {
        let name = if k == 2 {
            format!("ParticleData_Fluid_{k}.bgeo.gz")
        } else {
            format!("ParticleData_Fluid_{k}.bgeo")
        };
        let bytes = sample_bytes(&sample(k as f32));
        let data = if k == 2 { gzip(&bytes) } else { bytes };
        std::fs::write(dir.join(name), data).unwrap();
    }
    std::fs::write(dir.join("ParticleData_Other_1.bgeo"), b"not this one").unwrap();
    let files = find_bgeo_series(&dir, "ParticleData_Fluid_").unwrap();
    assert_eq!(files.len(), 3);
    let frames = read_bgeo_series(&files).unwrap();
    assert_eq!(frames.frame_ids, [1, 2, 10]);
    assert_eq!(frames.positions[2][2], [10.5, 1.0, -0.25]);

    let out = dir.join("scene.mcap");
    let source = DatasetSource {
        format: "splishsplash-partio-bgeo".into(),
        files: files.clone(),
        fps: 50.0,
    };
    write_dataset(&out, &frames, &source).unwrap();
    let (back, meta) = read_dataset(&out).unwrap();
    assert_eq!(back, frames);
    assert_eq!(meta["source_format"], "splishsplash-partio-bgeo");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The shared fixture's partio files hold, in every point's x word, the bits of its `id`
/// (0, 1e-45, 3e-45, ...: the x coordinate was overwritten when they were written); y, z,
/// w = 1 and the attributes are intact and equal the VTK export's. The frame reader refuses
/// such files rather than import x ≈ 0.
#[test]
fn splishsplash_partio_export_matches_its_vtk_export() {
    let dir = lf_test_support::require_shared!(SPLISHSPLASH);
    let bgeo = find_bgeo_series(dir.join("partio"), "ParticleData_fluid0_").unwrap();
    assert_eq!(bgeo.len(), 6);
    let vtk = read_vtk_series(&find_vtk_series(dir.join("vtk"), "ParticleData_fluid0_").unwrap())
        .unwrap();
    for (f, path) in bgeo.iter().enumerate() {
        let points = read_bgeo(path).unwrap();
        assert_eq!(points.len(), 1000);
        let ids = points.attribute("id").unwrap().ints();
        let v = points.attribute("velocity").unwrap().floats();
        let mut order: Vec<usize> = (0..1000).collect();
        order.sort_by_key(|&i| ids[i]);
        for (k, &i) in order.iter().enumerate() {
            let p = points.positions[i];
            assert_eq!(
                p[0].to_bits(),
                ids[i] as u32,
                "frame {f} point {i}: x word = id"
            );
            assert_eq!(
                p[1..3],
                vtk.positions[f][k][1..3],
                "frame {f} particle {k}: y, z"
            );
            assert_eq!(p[3], 1.0);
            assert_eq!(v[3 * i..3 * i + 3], vtk.velocities[f][k][..], "frame {f}");
        }
        let e = read_bgeo_frame(path).unwrap_err().to_string();
        assert!(e.contains("x coordinate") && e.contains("`id`"), "{e}");
    }
    let e = read_bgeo_series(&bgeo).unwrap_err().to_string();
    assert!(e.contains("ParticleData_fluid0_1.bgeo"), "{e}");
}

fn error_of(name: &str, bytes: &[u8]) -> String {
    let dir = scratch_dir("bad");
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    let e = read_bgeo_frame(&p).unwrap_err().to_string();
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(e.contains(name), "the message names the file: {e}");
    eprintln!("{e}");
    e
}

#[test]
fn malformed_and_truncated_files_name_the_file_and_field() {
    let good = sample_bytes(&sample(0.0));

    let e = error_of(
        "magic_1.bgeo",
        b"NotBgeo at all, longer than a header........",
    );
    assert!(e.contains("not a BGEO file"), "{e}");

    let mut v4 = good.clone();
    v4[5..9].copy_from_slice(&4i32.to_be_bytes());
    let e = error_of("version_1.bgeo", &v4);
    assert!(e.contains("`version`") && e.contains("V5"), "{e}");

    let e = error_of("header_1.bgeo", &good[..20]);
    assert!(
        e.contains("truncated") && e.contains("`nPointGroups`"),
        "{e}"
    );

    // Inside the definition of the second attribute (`velocity`).
    let at = good.windows(8).position(|w| w == b"velocity").unwrap();
    let e = error_of("defs_1.bgeo", &good[..at + 10]);
    assert!(e.contains("truncated") && e.contains("`velocity`"), "{e}");

    // Inside the point data (the end marker, detail values and definition are 23 bytes).
    let e = error_of("points_1.bgeo", &good[..good.len() - 40]);
    assert!(e.contains("truncated") && e.contains("point data"), "{e}");
    // After the points, inside the detail attribute's definition.
    let e = error_of("detail_1.bgeo", &good[..good.len() - 10]);
    assert!(
        e.contains("truncated") && e.contains("detail attribute `frame`"),
        "{e}"
    );

    let e = error_of("gzip_1.bgeo", &gzip(&good)[..60]);
    assert!(e.contains("gzip"), "{e}");

    // Houdini's `string` type and an unknown type code.
    let mut string_type = good.clone();
    let ty = at + 8 + 2;
    string_type[ty..ty + 4].copy_from_slice(&2i32.to_be_bytes());
    let e = error_of("string_1.bgeo", &string_type);
    assert!(e.contains("`velocity`") && e.contains("string"), "{e}");
    string_type[ty..ty + 4].copy_from_slice(&9i32.to_be_bytes());
    let e = error_of("type_1.bgeo", &string_type);
    assert!(e.contains("unknown type 9"), "{e}");

    // A negative count in the header.
    let mut neg = good.clone();
    neg[9..13].copy_from_slice(&(-3i32).to_be_bytes());
    let e = error_of("count_1.bgeo", &neg);
    assert!(e.contains("`nPoints`") && e.contains("-3"), "{e}");

    // No velocity attribute: renamed in its definition.
    let mut novel = good.clone();
    novel[at..at + 8].copy_from_slice(b"velocitx");
    let e = error_of("novel_1.bgeo", &novel);
    assert!(
        e.contains("attribute `velocity` missing") && e.contains("velocitx"),
        "{e}"
    );

    // Duplicate ids.
    let mut s = sample(0.0);
    s.ids = vec![1, 1, 0];
    let e = error_of("dup_1.bgeo", &sample_bytes(&s));
    assert!(e.contains("`id`") && e.contains("twice"), "{e}");
}
