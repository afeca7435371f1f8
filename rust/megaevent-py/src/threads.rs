//! Worker pools that survive `fork()`. A forked child inherits rayon's pools but not their
//! threads, so its first parallel call would wait for them forever: a torch `DataLoader` or a
//! `multiprocessing` pool forks like this once the parent has rendered a frame. Every kernel
//! runs through [`detach`], which in a forked child runs it on a pool of the child's own.

use megaevent_core::Error;
use pyo3::marker::Ungil;
use pyo3::Python;
use rayon::{ThreadPool, ThreadPoolBuilder};
use std::collections::HashMap;
use std::ptr;
use std::sync::atomic::{AtomicPtr, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

/// The process that ran the first kernel: rayon's global pool, if started, belongs to it.
static FIRST: OnceLock<u32> = OnceLock::new();

/// Runs `f` without the GIL, on rayon's global pool in the process that started it and on a
/// pool of its own in any process forked from there. A child builds that pool with the same
/// default size as the global one (`RAYON_NUM_THREADS`, else every CPU), as if it had been
/// started afresh.
pub(crate) fn detach<T, F>(py: Python<'_>, f: F) -> Result<T, Error>
where
    T: Ungil + Send,
    F: Ungil + Send + FnOnce() -> Result<T, Error>,
{
    py.detach(|| {
        let pid = std::process::id();
        if *FIRST.get_or_init(|| pid) == pid {
            f()
        } else {
            forked_pool(pid)?.install(f)
        }
    })
}

/// This forked process's pool, built on its first call; a fork of a fork builds another.
fn forked_pool(pid: u32) -> Result<&'static ThreadPool, Error> {
    // Lock-free: a mutex held by another thread at fork time would stay locked in the child.
    static POOL: AtomicPtr<(u32, ThreadPool)> = AtomicPtr::new(ptr::null_mut());
    let seen = POOL.load(Ordering::Acquire);
    // SAFETY: the pointer is null or a leaked box, never freed (a parent's pool may still be
    // referenced, and its threads are gone, so it is left as it is).
    if let Some((owner, pool)) = unsafe { seen.as_ref() } {
        if *owner == pid {
            return Ok(pool);
        }
    }
    let fresh = Box::into_raw(Box::new((pid, build(ThreadPoolBuilder::new())?)));
    match POOL.compare_exchange(seen, fresh, Ordering::AcqRel, Ordering::Acquire) {
        // SAFETY: `fresh` is now leaked in `POOL`.
        Ok(_) => Ok(unsafe { &(*fresh).1 }),
        Err(won) => {
            // Another thread of this process built one first: use it and drop ours.
            // SAFETY: `fresh` was never shared; `won` is a leaked box as above.
            drop(unsafe { Box::from_raw(fresh) });
            Ok(unsafe { &(*won).1 })
        }
    }
}

/// The conversion's pools by worker count, and the process that built them.
type Sized = (u32, HashMap<usize, Arc<ThreadPool>>);

/// The conversion's pool of `workers` threads, kept per worker count (building one per batch
/// would spawn threads for every chunk of a long conversion) and rebuilt after a fork.
pub(crate) fn sized(workers: usize) -> Result<Arc<ThreadPool>, Error> {
    static POOLS: OnceLock<Mutex<Sized>> = OnceLock::new();
    let pid = std::process::id();
    let mut guard = POOLS.get_or_init(|| Mutex::new((pid, HashMap::new()))).lock().unwrap_or_else(|e| e.into_inner());
    let (owner, pools) = &mut *guard;
    if *owner != pid {
        // The parent's pools have no threads here: leaked, as in `forked_pool`.
        std::mem::forget(std::mem::take(pools));
        *owner = pid;
    }
    if let Some(p) = pools.get(&workers) {
        return Ok(p.clone());
    }
    let p = Arc::new(build(ThreadPoolBuilder::new().num_threads(workers).thread_name(|i| format!("megaevent-convert-{i}")))?);
    pools.insert(workers, p.clone());
    Ok(p)
}

fn build(builder: ThreadPoolBuilder) -> Result<ThreadPool, Error> {
    builder.build().map_err(|e| Error::invalid(format!("cannot start worker threads: {e}")))
}
