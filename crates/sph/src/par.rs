//! Per-particle loops on a few threads. Every entry is computed by one thread exactly as
//! the sequential loop computes it, so results do not depend on the thread count.

/// Below this many entries a loop stays on the calling thread (spawning costs more).
const MIN_PARALLEL: usize = 1024;

/// The threads a solver uses by default: all the machine offers.
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// `f(i, &mut out[i])` for every `i`, on up to `threads` threads over contiguous ranges
/// (the calling thread takes the first).
pub fn par_rows<T: Send>(threads: usize, out: &mut [T], f: impl Fn(usize, &mut T) + Sync) {
    let n = out.len();
    if threads <= 1 || n < MIN_PARALLEL {
        for (i, o) in out.iter_mut().enumerate() {
            f(i, o);
        }
        return;
    }
    let chunk = n.div_ceil(threads);
    let f = &f;
    std::thread::scope(|s| {
        let mut parts = out.chunks_mut(chunk).enumerate();
        let first = parts.next();
        for (c, part) in parts {
            s.spawn(move || {
                for (k, o) in part.iter_mut().enumerate() {
                    f(c * chunk + k, o);
                }
            });
        }
        if let Some((_, part)) = first {
            for (i, o) in part.iter_mut().enumerate() {
                f(i, o);
            }
        }
    });
}

/// `f(range)` for `threads` contiguous ranges covering `0..n`, results in range order.
pub fn par_ranges<R: Send>(
    threads: usize,
    n: usize,
    f: impl Fn(std::ops::Range<usize>) -> R + Sync,
) -> Vec<R> {
    if threads <= 1 || n < MIN_PARALLEL {
        return vec![f(0..n)];
    }
    let chunk = n.div_ceil(threads);
    let f = &f;
    std::thread::scope(|s| {
        let handles: Vec<_> = (chunk..n)
            .step_by(chunk)
            .map(|a| s.spawn(move || f(a..(a + chunk).min(n))))
            .collect();
        let mut out = vec![f(0..chunk)];
        out.extend(
            handles
                .into_iter()
                .map(|h| h.join().expect("worker panicked")),
        );
        out
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_entry_once_whatever_the_thread_count() {
        for n in [0, 5, 1023, 1024, 5000] {
            let want: Vec<u64> = (0..n as u64).map(|i| i * i + 1).collect();
            for threads in [1, 2, 3, 8] {
                let mut got = vec![0u64; n];
                par_rows(threads, &mut got, |i, o| *o = (i * i + 1) as u64);
                assert_eq!(got, want, "n {n} threads {threads}");
                let ranges = par_ranges(threads, n, |r| r);
                let flat: Vec<usize> = ranges.into_iter().flatten().collect();
                assert_eq!(flat, (0..n).collect::<Vec<_>>(), "n {n} threads {threads}");
            }
        }
    }
}
