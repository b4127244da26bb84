//! How many threads the nn code may use here: the ambient rayon pool's, unless the caller runs
//! it [`serial`]ly.
//!
//! Small networks use two cores best by putting independent work on each (SAC's twin critics,
//! two nets of BiCQL-ML) rather than by splitting one batch of 256 across both. Inside
//! `rayon::join(|| serial(|| critic_1), || serial(|| critic_2))` each critic runs entirely on
//! its own worker, with serial GEMMs and an unsplit batch.

use std::cell::Cell;

thread_local! {
    static SERIAL: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with every nn operation on the calling thread only (no batch split, serial GEMMs,
/// serial Adam).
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
}
