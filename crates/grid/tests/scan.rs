//! The GPU scan against its CPU twin, exactly, across the level boundaries of the chunked
//! scheme (CHUNK = 128 per invocation).
mod common;

use common::{Rng, gpu};
use lf_grid::{Scan, exclusive_scan_cpu, scan::CHUNK};

fn check(n: usize, max: u32, scan: &mut Scan) {
    let mut rng = Rng::new(n as u64 + 7);
    let counts: Vec<u32> = (0..n)
        .map(|_| {
            if max == u32::MAX {
                rng.next_u32()
            } else {
                rng.next_u32() % (max + 1)
            }
        })
        .collect();
    let got = scan.run(gpu(), &counts);
    let want = exclusive_scan_cpu(&counts);
    assert_eq!(got.len(), n + 1);
    if let Some(i) = got.iter().zip(&want).position(|(a, b)| a != b) {
        panic!(
            "scan of {n}: first difference at {i}: gpu {} cpu {}",
            got[i], want[i]
        );
    }
}

#[test]
fn scan_matches_cpu_on_all_sizes() {
    let mut scan = Scan::new(gpu());
    for n in [
        0,
        1,
        63,
        64,
        65,
        CHUNK - 1,
        CHUNK,
        CHUNK + 1,
        CHUNK * CHUNK,
        CHUNK * CHUNK + 1,
        100_000,
        3_000_000,
    ] {
        check(n, 60, &mut scan);
    }
    // Reused (smaller again) after the large sizes grew its buffers.
    check(1000, 60, &mut scan);
}

#[test]
fn scan_wraps_like_u32() {
    let mut scan = Scan::new(gpu());
    check(70_000, u32::MAX, &mut scan);
}
