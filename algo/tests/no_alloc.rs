//! The virtual preparation's per-sample path allocates nothing: a counting global
//! allocator watches `VirtualPreparation::next_sample` (network steps, noise, nerve
//! with PY copies, truth spikes and bursts) over several cycles.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use hybrot_algo::pyloric_model::{PreparationParams, VirtualPreparation};
use hybrot_algo::TruthRecord;

struct Counting;

thread_local! {
    // Const-initialised: reading it never allocates.
    static WATCHING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if WATCHING.with(Cell::get) {
            ALLOCATIONS.with(|a| a.set(a.get() + 1));
        }
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `alloc` above, i.e. from the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if WATCHING.with(Cell::get) {
            ALLOCATIONS.with(|a| a.set(a.get() + 1));
        }
        // SAFETY: as for `alloc` and `dealloc`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn next_sample_allocates_nothing() {
    let params = PreparationParams {
        py_copies: 4,
        ..PreparationParams::default()
    };
    let mut prep = VirtualPreparation::new(params).expect("defaults validate");
    let mut out = [0.0f32; 2];
    let (mut spikes, mut bursts) = (0usize, 0usize);
    let mut count = |t: TruthRecord| match t {
        TruthRecord::Spike { .. } => spikes += 1,
        TruthRecord::Burst { .. } => bursts += 1,
    };
    ALLOCATIONS.with(|a| a.set(0));
    WATCHING.with(|w| w.set(true));
    // 5 s: about four cycles, with current steps in and out.
    for i in 0..50_000u64 {
        let current = if (20_000..25_000).contains(&i) {
            -0.01
        } else {
            0.0
        };
        prep.next_sample(current, &mut out, &mut count);
    }
    WATCHING.with(|w| w.set(false));
    assert_eq!(ALLOCATIONS.with(Cell::get), 0);
    assert!(
        spikes > 100 && bursts >= 9,
        "{spikes} spikes, {bursts} bursts"
    );
}
