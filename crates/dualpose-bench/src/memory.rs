//! This machine's memory read bandwidth, which bounds every pass that streams the network's
//! weights (the batch-1 aggregation FCs, the Adam update).

use std::time::Instant;

use rayon::prelude::*;

/// Values in the streamed buffer: 512 MB of f32, far beyond any cache.
const VALUES: usize = 128 << 20;

/// Read bandwidth in GB/s (10^9 bytes per second): the median of 5 parallel sums over a 512 MB
/// buffer, on every core rayon uses.
pub fn read_bandwidth_gb_s() -> f64 {
    let buffer: Vec<f32> = (0..VALUES)
        .into_par_iter()
        .map(|i| (i % 7) as f32)
        .collect();
    let mut times = Vec::with_capacity(5);
    let mut total = 0.0f64;
    for _ in 0..6 {
        let start = Instant::now();
        let sum: f64 = buffer
            .par_chunks(1 << 16)
            .map(|chunk| f64::from(lane_sum(chunk)))
            .sum();
        times.push(start.elapsed().as_secs_f64());
        total += sum;
    }
    std::hint::black_box(total);
    // The first pass warms the pages and the threads.
    let mut timed = times.split_off(1);
    timed.sort_by(f64::total_cmp);
    (VALUES * 4) as f64 / timed[timed.len() / 2] / 1e9
}

/// A sum in 16 independent lanes, so that the compiler vectorises it and the loop is limited by
/// memory, not by the latency of one chain of additions.
fn lane_sum(values: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 16];
    let mut blocks = values.chunks_exact(16);
    for block in &mut blocks {
        for (lane, v) in lanes.iter_mut().zip(block) {
            *lane += v;
        }
    }
    lanes.iter().sum::<f32>() + blocks.remainder().iter().sum::<f32>()
}
