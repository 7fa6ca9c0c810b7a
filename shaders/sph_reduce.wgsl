// One level of a fixed-order reduction: invocation c reduces src[c*256 ..][..256] and
// writes dst[dst_offset + c]; the host repeats levels until one value is left. No atomics,
// no barriers: the same bits every run, and the loop in one invocation stays bounded.
//   mode 0: sum as the pairwise tree of dfsph::reduce_sum (pairs (2k, 2k+1) level by
//           level, an odd tail carried). A binary counter builds each 256-aligned chunk's
//           subtree; since 256 is a power of two, chunk sums are exactly the tree's nodes
//           at level 8, so the levels together give reduce_sum's bits.
//   mode 1: max (exact in any order).
//   mode 2: max, then the CFL step (cfl_time_step) from max(0.1, max |v + a h|^2):
//           h = factor 0.4 (2r) / sqrt(.), clamped, written as the state record.
//!include sph_common

@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;

const CHUNK: u32 = 256u;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let c = flat_index(gid, nwg);
    let start = c * CHUNK;
    if (start >= P.len) { return; }
    let end = min(start + CHUNK, P.len);
    var acc = 0.0;
    if (P.mode == 0u) {
        // stack[l]: the sum of the last complete block of 2^l entries not yet paired.
        var stack: array<f32, 9>;
        var count = 0u;
        for (var i = start; i < end; i++) {
            var s = src[i];
            var l = 0u;
            var carry = count;
            while ((carry & 1u) == 1u) {
                s = stack[l] + s;
                carry = carry >> 1u;
                l++;
            }
            stack[l] = s;
            count++;
        }
        // The unpaired blocks, latest (lowest level) first: earlier + later.
        var have = false;
        for (var l = 0u; l < 9u; l++) {
            if (((count >> l) & 1u) == 1u) {
                acc = select(stack[l], stack[l] + acc, have);
                have = true;
            }
        }
    } else {
        acc = src[start];
        for (var i = start + 1u; i < end; i++) {
            acc = max(acc, src[i]);
        }
    }
    if (P.mode == 2u) {
        let max_vel = max(0.1, acc);
        let diameter = 2.0 * P.particle_radius;
        var h = P.cfl_factor * 0.4 * (diameter / sqrt(max_vel));
        h = max(min(h, P.cfl_max), P.cfl_min);
        dst[STATE_H] = h;
        dst[STATE_INV_H] = 1.0 / h;
        dst[STATE_H2] = h * h;
        dst[STATE_INV_H2] = 1.0 / (h * h);
        return;
    }
    dst[P.dst_offset + c] = acc;
}
