//! How many threads the nn code may use here: the ambient rayon pool's, unless the caller runs
//! it [`serial`]ly.
//!
//! Small networks use two cores best by putting independent work on each (SAC's twin critics,
//! two nets of BiCQL-ML) rather than by splitting one batch of 256 across both. Inside
//! `rayon::join(|| serial(|| critic_1), || serial(|| critic_2))` each critic runs entirely on
//! its own worker, with serial GEMMs. (Either way the bits are those of one thread: no pass
//! splits its batch, and the `gemm` crate splits a product by output, never along a sum.)

use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};

thread_local! {
    static SERIAL: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with every nn operation on the calling thread only (serial GEMMs, serial Adam).
pub fn serial<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            SERIAL.with(|s| s.set(self.0));
        }
    }
    let _restore = Restore(SERIAL.with(|s| s.replace(true)));
    f()
}

/// The threads nn operations may use on this thread now: 1 inside [`serial`], else the size of
/// the current rayon pool.
pub fn available() -> usize {
    if SERIAL.with(Cell::get) {
        1
    } else {
        rayon::current_num_threads()
    }
}

/// Runs `f` with the pool's other workers kept awake: each waits for work by spinning
/// (executing any job the pool has: the halves of `f`'s own `rayon::join`s) until `f` returns.
///
/// Why: an idle rayon worker parks on a futex, and on these virtual machines waking a parked
/// worker costs 50–110 µs, about the time of one critic pass at batch 256. An update that
/// alternates short serial stretches (sampling, targets, the actor's head) with joins paid that
/// wake at almost every join (measured: a `join` of two 50 µs halves after 100 µs of serial work
/// cost 87 µs more than 50 µs; inside `keep_workers_awake`, 7 µs). The results do not change:
/// which thread runs a job never changes what it computes.
///
/// A waiting worker yields its core to the OS between looks for work (a runnable process of
/// another run gets it), so it costs a busy core only on an otherwise idle machine; it belongs
/// around work that keeps the pool busy most of the time (training updates). Never blocks: if no worker picks up a spinner (a 1-thread
/// pool, or every worker busy), `f` runs alone and the spinner then returns at once.
///
/// ```
/// use bicql_core::nn::threads::keep_workers_awake;
/// let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
/// let sum = pool.install(|| keep_workers_awake(|| {
///     let (a, b) = rayon::join(|| (0..1000u64).sum::<u64>(), || (1000..2000u64).sum::<u64>());
///     a + b
/// }));
/// assert_eq!(sum, (0..2000u64).sum::<u64>());
/// ```
pub fn keep_workers_awake<R>(f: impl FnOnce() -> R) -> R {
    let spinners = rayon::current_num_threads().saturating_sub(1);
    if spinners == 0 || rayon::current_thread_index().is_none() || available() == 1 {
        return f();
    }
    let done = AtomicBool::new(false);
    let caller = rayon::current_thread_index();
    rayon::in_place_scope(|scope| {
        for _ in 0..spinners {
            scope.spawn(|_| {
                // The caller itself may pick a spinner up while it waits inside `f`: it must go
                // back to waiting, not spin until `f` (which it is running) ends.
                if rayon::current_thread_index() == caller {
                    return;
                }
                while !done.load(Ordering::Acquire) {
                    if rayon::yield_now() != Some(rayon::Yield::Executed) {
                        // Offer the core to any other process: on a loaded machine a pure spin
                        // would take CPU from the caller's own critical path.
                        std::thread::yield_now();
                    }
                }
            });
        }
        let out = f();
        done.store(true, Ordering::Release);
        out
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serial_is_scoped_to_the_closure_and_thread() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        pool.install(|| {
            assert_eq!(available(), 2);
            assert_eq!(serial(available), 1);
            assert_eq!(serial(|| serial(available)), 1);
            assert_eq!(available(), 2);
            let (a, b) = rayon::join(|| serial(available), available);
            assert_eq!((a, b), (1, 2));
        });
    }

    #[test]
    fn keep_workers_awake_returns_what_its_work_returns_on_any_pool() {
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let (sums, inside) = pool.install(|| {
                keep_workers_awake(|| {
                    let sums: Vec<u64> = (0..50u64)
                        .map(|k| {
                            let (a, b) = rayon::join(|| (0..k).sum::<u64>(), || serial(|| (k..2 * k).sum::<u64>()));
                            a + b
                        })
                        .collect();
                    (sums, available())
                })
            });
            assert_eq!(sums, (0..50u64).map(|k| (0..2 * k).sum::<u64>()).collect::<Vec<_>>());
            assert_eq!(inside, threads, "the work sees the whole pool");
        }
        // Outside any pool it simply runs the work.
        assert_eq!(keep_workers_awake(|| 7), 7);
    }
}
