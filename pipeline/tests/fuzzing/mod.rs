//! What the property tests share: a global allocator that records the largest allocation,
//! and random mutations of a file's bytes (bits flipped, runs overwritten with large length
//! values, truncation, bytes inserted).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use proptest::prelude::*;

pub struct Counting;

pub static LARGEST: AtomicUsize = AtomicUsize::new(0);
/// The tests that measure LARGEST run one at a time (cargo runs tests on parallel threads).
pub static MEASURING: std::sync::Mutex<()> = std::sync::Mutex::new(());

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        LARGEST.fetch_max(l.size(), Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        LARGEST.fetch_max(n, Ordering::Relaxed);
        unsafe { System.realloc(p, l, n) }
    }
}

/// Runs `f` alone (tests run on parallel threads) and returns the largest allocation it made.
pub fn largest_allocation(f: impl FnOnce()) -> usize {
    let _serial = MEASURING.lock().unwrap_or_else(|e| e.into_inner());
    LARGEST.store(0, Ordering::Relaxed);
    f();
    LARGEST.load(Ordering::Relaxed)
}

#[derive(Debug, Clone)]
pub enum Mutation {
    Flip { at: usize, mask: u8 },
    BigU32 { at: usize, value: u32 },
    Truncate { at: usize },
    Insert { at: usize, bytes: Vec<u8> },
}

pub fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 1u8..=255).prop_map(|(at, mask)| Mutation::Flip { at, mask }),
        (any::<usize>(), prop_oneof![Just(u32::MAX), Just(0x7fff_ffff), Just(0), 1u32..100_000]).prop_map(|(at, value)| Mutation::BigU32 { at, value }),
        any::<usize>().prop_map(|at| Mutation::Truncate { at }),
        (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..16)).prop_map(|(at, bytes)| Mutation::Insert { at, bytes }),
    ]
}

pub fn apply(mut b: Vec<u8>, ms: &[Mutation]) -> Vec<u8> {
    for m in ms {
        if b.is_empty() {
            break;
        }
        match m {
            Mutation::Flip { at, mask } => {
                let i = at % b.len();
                b[i] ^= mask;
            }
            Mutation::BigU32 { at, value } => {
                let i = at % b.len();
                for (k, byte) in value.to_le_bytes().iter().enumerate() {
                    if i + k < b.len() {
                        b[i + k] = *byte;
                    }
                }
            }
            Mutation::Truncate { at } => b.truncate(at % b.len()),
            Mutation::Insert { at, bytes } => {
                let i = at % b.len();
                b.splice(i..i, bytes.iter().copied());
            }
        }
    }
    b
}
