//! The operating-system calls the kernels make, each a hint or a measurement whose failure
//! changes no result: one place for the `unsafe` and the `cfg`s.

/// Asks for the cache line at `at` ahead of a use; a hint that never faults, whatever the
/// address (a write-intent prefetchw is no faster: `benches/NOTES.md`).
#[inline(always)]
pub(crate) fn prefetch_line(at: *const i8) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch reads nothing architecturally; SSE is part of x86_64.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(at)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = at;
}

/// Asks for transparent huge pages on a large, still untouched buffer, as NumPy does for its
/// own arrays: a stack of frames is written once, and faulting it in 4 KiB at a time cost a
/// tenth of the windowed rendering here.
pub(crate) fn huge_pages<T>(v: &[T]) {
    #[cfg(target_os = "linux")]
    {
        const HUGE: usize = 2 << 20;
        let (start, end) = (v.as_ptr() as usize, v.as_ptr() as usize + std::mem::size_of_val(v));
        let (lo, hi) = (start.next_multiple_of(HUGE), end / HUGE * HUGE);
        if hi >= lo + 2 * HUGE {
            // SAFETY: advice only, on whole pages inside the buffer; failure changes nothing.
            unsafe { libc::madvise(lo as *mut libc::c_void, hi - lo, libc::MADV_HUGEPAGE) };
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = v;
}

/// Gives free heap memory back to the system: glibc keeps freed memory in its arenas for reuse,
/// so without this a frame of a whole recording would leave the process hundreds of MB larger
/// after its buffers were freed.
pub(crate) fn malloc_trim() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only returns free memory to the system.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// CPU time of the calling thread, in nanoseconds, where the system keeps one.
#[cfg(unix)]
pub(crate) fn thread_cpu_nanos() -> Option<u64> {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec into the valid pointer it is given.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    (rc == 0).then(|| ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64)
}

#[cfg(not(unix))]
pub(crate) fn thread_cpu_nanos() -> Option<u64> {
    None
}
