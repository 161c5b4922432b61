//! The counting global allocator the allocation tests share. It counts per thread as well
//! ([`thread_allocs`]), so that a test's count is not disturbed by the harness's or another
//! test's threads.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

/// Allocations (and reallocations) since the process started, every thread.
pub static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // const-initialised, no destructor: safe to touch from inside the allocator
    static LOCAL: Cell<usize> = const { Cell::new(0) };
}

fn bump() {
    ALLOCS.fetch_add(1, Ordering::SeqCst);
    let _ = LOCAL.try_with(|c| c.set(c.get() + 1));
}

/// Allocations (and reallocations) this thread has made.
#[allow(dead_code)]
pub fn thread_allocs() -> usize {
    LOCAL.try_with(Cell::get).unwrap_or(0)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        bump();
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        bump();
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The allocations `f` makes, and its result.
#[allow(dead_code)]
pub fn count<R>(f: impl FnOnce() -> R) -> (usize, R) {
    let before = thread_allocs();
    let r = f();
    (thread_allocs() - before, r)
}
