//! How the process's allocator treats the network's large buffers.
//!
//! glibc's `malloc` serves every block above its mmap threshold (at most 32 MB) with a fresh
//! `mmap` and gives it back with `munmap` when freed. The paper network allocates and frees
//! hundreds of megabytes per step (aggregation weights' gradients, the implicit decoder's
//! activations, the Adam moments during refinement), so each step pays a page fault for every
//! 4 KiB page of those buffers: a sixth to a third of a paper-network training step and about
//! half of a refinement iteration on the 2-core reference machine (`docs/benchmarks.md`).
//! [`keep_freed_memory`] makes `malloc` serve those blocks from its heap and keep freed memory
//! for reuse instead.

/// Asks glibc's `malloc` to serve large blocks from its heap rather than from `mmap`, and to
/// keep up to 2 GB of freed memory for reuse rather than return it to the system. Returns
/// whether the settings took effect; on other C libraries it does nothing and returns `false`.
///
/// Call it once, first thing in `main`, before any thread starts: the `dualpose` binary does.
/// The cost is that the process's resident memory stays near its peak after a large free.
pub fn keep_freed_memory() -> bool {
    imp::keep_freed_memory()
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
mod imp {
    /// Memory `malloc` keeps free at the top of its heap before returning it to the system.
    const TRIM_THRESHOLD: libc::c_int = libc::c_int::MAX;
    /// Extra memory requested each time the heap grows, so that it grows in few steps.
    const TOP_PAD: libc::c_int = 256 << 20;

    pub fn keep_freed_memory() -> bool {
        // SAFETY: `mallopt` only changes allocator parameters; glibc documents these three as
        // safe to set at any time, and each call is checked.
        unsafe {
            libc::mallopt(libc::M_MMAP_MAX, 0) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
                && libc::mallopt(libc::M_TOP_PAD, TOP_PAD) == 1
        }
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
mod imp {
    pub fn keep_freed_memory() -> bool {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn the_settings_take_effect_and_large_blocks_still_allocate() {
        assert!(super::keep_freed_memory());
        // A block far above the old mmap threshold, written, freed and allocated again.
        for _ in 0..2 {
            let block = vec![1u8; 96 << 20];
            assert_eq!(
                block.iter().map(|&b| usize::from(b)).sum::<usize>(),
                96 << 20
            );
        }
    }
}
