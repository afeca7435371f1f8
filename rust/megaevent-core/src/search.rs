//! Exact inner-product top-k of a few queries against a database of rows, reading the database
//! once: the search one query at a time makes (a localisation request), where a matrix product
//! would write every score out and read it back to select the best.
//!
//! The order is total: higher score first, equal scores to the lower row. Each row's score is
//! computed the same way whatever the split of rows between threads (16 lanes, reduced in a
//! fixed tree, no fused multiply-add), so results are the same bytes on every machine and thread
//! count, and at every SIMD level (the lanes sit in SSE or AVX registers, chosen by
//! [`crate::sys::cpu::level`]).

use crate::sys::cpu::{self, Level};
use crate::error::{Error, Result};
use rayon::prelude::*;

/// Rows one task scores: large enough to amortise the task, small enough to spread 100k rows over many cores.
const ROWS_PER_TASK: usize = 1024;
const LANES: usize = 16;

/// The `k` best rows of `database` (`n x dim`, row-major) for each of the `q` queries (`q x dim`):
/// `(scores, rows)`, each `q x k` row-major, best first.
pub fn top_k(database: &[f32], dim: usize, queries: &[f32], k: usize) -> Result<(Vec<f32>, Vec<i64>)> {
    if dim == 0 {
        return Err(Error::invalid("descriptors must have a positive dimension"));
    }
    if database.len() % dim != 0 || queries.len() % dim != 0 {
        return Err(Error::Length(format!("database ({}) and queries ({}) must both be whole rows of {dim}", database.len(), queries.len())));
    }
    let n = database.len() / dim;
    if k == 0 || k > n {
        return Err(Error::invalid(format!("k must be in 1..={n} (the database's rows), got {k}")));
    }
    let nq = queries.len() / dim;
    let wide = cpu::level() >= Level::Avx2;
    let parts: Vec<Vec<Best>> = database
        .par_chunks(ROWS_PER_TASK * dim)
        .enumerate()
        .map(|(task, rows)| {
            let mut best: Vec<Best> = (0..nq).map(|_| Best::new(k)).collect();
            let first = (task * ROWS_PER_TASK) as i64;
            let mut quads = rows.chunks_exact(4 * dim);
            for (p, four) in (&mut quads).enumerate() {
                let (a, rest) = four.split_at(dim);
                let (b, rest) = rest.split_at(dim);
                let (c, d) = rest.split_at(dim);
                for (bq, query) in best.iter_mut().zip(queries.chunks_exact(dim)) {
                    let s4 = dots([a, b, c, d], query, wide);
                    for (j, s) in s4.into_iter().enumerate() {
                        bq.offer(s, first + (4 * p + j) as i64);
                    }
                }
            }
            let done = rows.len() / dim - quads.remainder().len() / dim;
            for (j, row) in quads.remainder().chunks_exact(dim).enumerate() {
                for (bq, query) in best.iter_mut().zip(queries.chunks_exact(dim)) {
                    bq.offer(dots([row], query, wide)[0], first + (done + j) as i64);
                }
            }
            best
        })
        .collect();
    let mut scores = Vec::with_capacity(nq * k);
    let mut ids = Vec::with_capacity(nq * k);
    for qi in 0..nq {
        let mut all: Vec<(f32, i64)> = parts.iter().flat_map(|p| p[qi].items.iter().copied()).collect();
        all.sort_unstable_by(|a, b| order(*a, *b));
        for &(s, i) in &all[..k] {
            scores.push(s);
            ids.push(i);
        }
    }
    Ok((scores, ids))
}

/// Higher score first, then the lower row; NaN after every number.
fn order(a: (f32, i64), b: (f32, i64)) -> std::cmp::Ordering {
    b.0.partial_cmp(&a.0).unwrap_or_else(|| a.0.is_nan().cmp(&b.0.is_nan())).then(a.1.cmp(&b.1))
}

/// The `k` best `(score, row)` seen so far, unordered, with the worst of them tracked.
struct Best {
    items: Vec<(f32, i64)>,
    k: usize,
    worst: usize,
}

impl Best {
    fn new(k: usize) -> Self {
        Best { items: Vec::with_capacity(k), k, worst: 0 }
    }

    #[inline]
    fn offer(&mut self, score: f32, id: i64) {
        if self.items.len() < self.k {
            self.items.push((score, id));
            if self.items.len() == self.k {
                self.find_worst();
            }
            return;
        }
        // Rows arrive in increasing order, so a score equal to the worst one never displaces it.
        if order((score, id), self.items[self.worst]) == std::cmp::Ordering::Less {
            self.items[self.worst] = (score, id);
            self.find_worst();
        }
    }

    fn find_worst(&mut self) {
        let mut w = 0;
        for (i, &it) in self.items.iter().enumerate() {
            if order(it, self.items[w]) == std::cmp::Ordering::Greater {
                w = i;
            }
        }
        self.worst = w;
    }
}

/// `sum(row * q)` of each row, in 16 lanes (lane `l` takes elements `l, l + 16, ...`) reduced
/// pairwise: the same sum on every machine, however many rows are scored together. Two rows at a
/// time share each load of the query.
#[inline]
fn dots<const R: usize>(rows: [&[f32]; R], q: &[f32], wide: bool) -> [f32; R] {
    let n = q.len();
    let whole = n / LANES * LANES;
    let (rows_whole, q_whole) = (rows.map(|r| &r[..whole]), &q[..whole]);
    #[cfg(target_arch = "x86_64")]
    // SAFETY: `wide` is set only where cpu::level (never above the CPU's) has AVX2.
    let mut lanes = if wide { unsafe { lanes_avx2(rows_whole, q_whole) } } else { lanes_of(rows_whole, q_whole) };
    #[cfg(not(target_arch = "x86_64"))]
    let mut lanes = { let _ = wide; lanes_of(rows_whole, q_whole) };
    let mut out = [0f32; R];
    for (acc, (row, o)) in lanes.iter_mut().zip(rows.iter().zip(out.iter_mut())) {
        for (l, (x, y)) in row[whole..n].iter().zip(&q[whole..n]).enumerate() {
            acc[l] += x * y;
        }
        let mut width = LANES;
        while width > 1 {
            width /= 2;
            for l in 0..width {
                acc[l] += acc[l + width];
            }
        }
        *o = acc[0];
    }
    out
}

/// The 16 lane sums of each row against `q`, all of whole 16-element chunks. On x86-64 the lanes
/// are SSE registers, part of the baseline (the compiler's own vectorisation of the plain loop
/// shuffled more than it multiplied).
#[cfg(target_arch = "x86_64")]
#[inline]
fn lanes_of<const R: usize>(rows: [&[f32]; R], q: &[f32]) -> [[f32; LANES]; R] {
    use std::arch::x86_64::{__m128, _mm_add_ps, _mm_loadu_ps, _mm_mul_ps, _mm_setzero_ps, _mm_storeu_ps};
    assert!(q.len() % LANES == 0 && rows.iter().all(|r| r.len() == q.len()));
    let mut lanes = [[0f32; LANES]; R];
    // SAFETY: SSE is part of the x86-64 baseline, and every 4-float load lies inside its slice
    // (each `q.len()` long, a multiple of 16, as asserted).
    unsafe {
        let mut acc: [[__m128; LANES / 4]; R] = [[_mm_setzero_ps(); LANES / 4]; R];
        let mut i = 0;
        while i < q.len() {
            for g in 0..LANES / 4 {
                let y = _mm_loadu_ps(q.as_ptr().add(i + 4 * g));
                for r in 0..R {
                    acc[r][g] = _mm_add_ps(acc[r][g], _mm_mul_ps(_mm_loadu_ps(rows[r].as_ptr().add(i + 4 * g)), y));
                }
            }
            i += LANES;
        }
        for r in 0..R {
            for g in 0..LANES / 4 {
                _mm_storeu_ps(lanes[r].as_mut_ptr().add(4 * g), acc[r][g]);
            }
        }
    }
    lanes
}

/// [`lanes_of`] with each row's 16 lanes in two AVX registers: the same multiplications and
/// additions lane for lane (no fused multiply-add), so the same bits, in half the instructions.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn lanes_avx2<const R: usize>(rows: [&[f32]; R], q: &[f32]) -> [[f32; LANES]; R] {
    use std::arch::x86_64::{__m256, _mm256_add_ps, _mm256_loadu_ps, _mm256_mul_ps, _mm256_setzero_ps, _mm256_storeu_ps};
    assert!(q.len() % LANES == 0 && rows.iter().all(|r| r.len() == q.len()));
    let mut lanes = [[0f32; LANES]; R];
    let mut acc: [[__m256; LANES / 8]; R] = [[_mm256_setzero_ps(); LANES / 8]; R];
    let mut i = 0;
    while i < q.len() {
        for g in 0..LANES / 8 {
            // SAFETY: every 8-float load lies inside its slice (each `q.len()` long, a multiple of 16).
            let y = unsafe { _mm256_loadu_ps(q.as_ptr().add(i + 8 * g)) };
            for r in 0..R {
                acc[r][g] = _mm256_add_ps(acc[r][g], _mm256_mul_ps(unsafe { _mm256_loadu_ps(rows[r].as_ptr().add(i + 8 * g)) }, y));
            }
        }
        i += LANES;
    }
    for r in 0..R {
        for g in 0..LANES / 8 {
            // SAFETY: lane block `g` of row `r`'s 16 lanes.
            unsafe { _mm256_storeu_ps(lanes[r].as_mut_ptr().add(8 * g), acc[r][g]) };
        }
    }
    lanes
}

#[cfg(not(target_arch = "x86_64"))]
#[inline]
fn lanes_of<const R: usize>(rows: [&[f32]; R], q: &[f32]) -> [[f32; LANES]; R] {
    rows.map(|r| scalar_lanes(r, q))
}

#[cfg(any(test, not(target_arch = "x86_64")))]
fn scalar_lanes(a: &[f32], b: &[f32]) -> [f32; LANES] {
    let mut lanes = [0f32; LANES];
    for (x, y) in a.chunks_exact(LANES).zip(b.chunks_exact(LANES)) {
        for l in 0..LANES {
            lanes[l] += x[l] * y[l];
        }
    }
    lanes
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(db: &[f32], dim: usize, q: &[f32], k: usize) -> Vec<(f32, i64)> {
        let mut all: Vec<(f32, i64)> = db.chunks_exact(dim).enumerate().map(|(i, r)| (dots([r], q, false)[0], i as i64)).collect();
        all.sort_by(|a, b| order(*a, *b));
        all.truncate(k);
        all
    }

    #[test]
    fn matches_a_full_sort_with_ties_to_the_lower_row_across_tasks() {
        let dim = 37; // not a multiple of the lanes
        let n = 3 * ROWS_PER_TASK + 5;
        let mut db: Vec<f32> = (0..n * dim).map(|i| ((i * 7919 % 1000) as f32) / 1000.0 - 0.5).collect();
        // the same row in three tasks: an exact tie straddling their boundaries
        let dup: Vec<f32> = db[..dim].to_vec();
        for r in [ROWS_PER_TASK - 1, ROWS_PER_TASK, 2 * ROWS_PER_TASK + 3] {
            db[r * dim..(r + 1) * dim].copy_from_slice(&dup);
        }
        let queries: Vec<f32> = dup.iter().chain(db[5 * dim..6 * dim].iter()).copied().collect();
        for k in [1, 3, 20, n] {
            let (s, i) = top_k(&db, dim, &queries, k).unwrap();
            for (qi, q) in queries.chunks_exact(dim).enumerate() {
                let want = brute(&db, dim, q, k);
                let got: Vec<(f32, i64)> = (0..k).map(|j| (s[qi * k + j], i[qi * k + j])).collect();
                assert_eq!(got, want, "k = {k}, query {qi}");
            }
        }
    }

    #[test]
    fn vector_lanes_equal_the_plain_loop_bit_for_bit() {
        let a: Vec<f32> = (0..16 * 40).map(|i| ((i * 2654435761usize % 10007) as f32).sin()).collect();
        let b: Vec<f32> = (0..16 * 40).map(|i| ((i * 40503usize % 9973) as f32).cos()).collect();
        let [one, two] = lanes_of([&a, &b], &b);
        assert_eq!(one.map(f32::to_bits), scalar_lanes(&a, &b).map(f32::to_bits));
        assert_eq!(two.map(f32::to_bits), scalar_lanes(&b, &b).map(f32::to_bits));
        assert_eq!(dots([&a, &b], &b, false), [dots([&a], &b, false)[0], dots([&b], &b, false)[0]]);
        #[cfg(target_arch = "x86_64")]
        if cpu::detected() >= Level::Avx2 {
            // SAFETY: the CPU has AVX2.
            let [w1, w2] = unsafe { lanes_avx2([&a, &b], &b) };
            assert_eq!((w1.map(f32::to_bits), w2.map(f32::to_bits)), (one.map(f32::to_bits), two.map(f32::to_bits)));
        }
    }

    #[test]
    fn bad_sizes_are_errors() {
        assert!(top_k(&[0.0; 6], 3, &[0.0; 3], 3).is_err()); // k > rows
        assert!(top_k(&[0.0; 6], 4, &[0.0; 4], 1).is_err()); // not whole rows
        assert!(top_k(&[0.0; 6], 3, &[0.0; 3], 0).is_err());
    }
}
