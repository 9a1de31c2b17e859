//! softtrack: declarative trajectory-tracking experiments on soft pneumatic actuators.
//!
//! One folder per layer, each module doc saying what it owns and which layers it may use;
//! a layer uses only the layers below it (tests/e2e/layers.rs checks every import). Bottom up:
//!
//! | layer | owns |
//! |---|---|
//! | `storage` | bounded reads and durable writes of every file |
//! | [`experiment`] | the file into a checked plan, the controllers, the trajectories |
//! | [`trial`] | one trial's loop, its safety checks, its backend, its statistics and outcome |
//! | [`records`] | the run folder's formats (logs, journal, run.json, heartbeat) and `--live` |
//! | [`analysis`] | tables, plots, CSV export, identification, gains |
//! | [`running`] | whole runs: run, resume and merge, the folder's tables and plots, teach, emulate, exit codes |
//! | [`cli`] | the arguments, one module per subcommand, the dispatch |
//!
//! The modules that the tests, benches and fuzz targets do not use are `pub(crate)`.

pub mod analysis;
pub mod cli;
pub mod experiment;
pub mod records;
pub mod running;
pub(crate) mod storage;
pub mod trial;

/// The unit tests' allocator: the system's, counting each thread's own allocations and the
/// bytes it holds (tests run side by side, and each measures what its own thread does).
#[cfg(test)]
pub(crate) mod counting {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    struct Counting;

    thread_local! {
        static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
        static HELD: Cell<i64> = const { Cell::new(0) };
        static PEAK: Cell<i64> = const { Cell::new(0) };
    }

    fn counted(grown: i64, allocation: bool) {
        // Not during a thread's teardown, when its locals are gone.
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + u64::from(allocation)));
        let _ = HELD.try_with(|h| {
            h.set(h.get() + grown);
            let _ = PEAK.try_with(|p| p.set(p.get().max(h.get())));
        });
    }

    // SAFETY: every call is handed to the system allocator as it came.
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            counted(layout.size() as i64, true);
            unsafe { System.alloc(layout) }
        }
        unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
            counted(layout.size() as i64, true);
            unsafe { System.alloc_zeroed(layout) }
        }
        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, size: usize) -> *mut u8 {
            counted(size as i64 - layout.size() as i64, true);
            unsafe { System.realloc(ptr, layout, size) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            counted(-(layout.size() as i64), false);
            unsafe { System.dealloc(ptr, layout) }
        }
    }

    #[global_allocator]
    static COUNTING: Counting = Counting;

    /// The allocations this thread has made so far.
    pub(crate) fn allocations() -> u64 {
        ALLOCATIONS.with(Cell::get)
    }

    /// `f`'s result, and the most bytes this thread held during it beyond what it held before.
    pub(crate) fn peak_during<T>(f: impl FnOnce() -> T) -> (T, u64) {
        let before = HELD.with(Cell::get);
        PEAK.with(|p| p.set(before));
        let out = f();
        (out, (PEAK.with(Cell::get) - before).max(0) as u64)
    }
}
