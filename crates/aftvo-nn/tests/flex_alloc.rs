//! burn's CPU backend allocates a matrix product's output once (the patch in
//! `vendor/burn-flex`, see `vendor/README.md`).
//!
//! burn-flex 0.22.1 allocates every product's output as a zeroed `Vec<u8>`, which cubecl's
//! `Bytes::from_bytes_vec` then copies into a second allocation aligned to 16 bytes: two
//! allocations of the output's size, a copy and a free per product, a seventh of a paper-size
//! training step's time here. This binary counts the allocations of the output's exact size
//! during one product (its own global allocator, so it is one test file of one test).

use burn::tensor::{Device, Tensor, TensorData};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

/// The allocator counts allocations of `WATCHED` bytes (0: none).
struct Counting;

static WATCHED: AtomicUsize = AtomicUsize::new(0);
static SEEN: AtomicUsize = AtomicUsize::new(0);

impl Counting {
    fn count(layout: Layout) {
        let watched = WATCHED.load(Ordering::Relaxed);
        if watched != 0 && layout.size() == watched {
            SEEN.fetch_add(1, Ordering::Relaxed);
        }
    }
}

// SAFETY: every call is passed on to `System` unchanged; counting allocates nothing.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        Self::count(layout);
        // SAFETY: the caller's layout, as `GlobalAlloc::alloc` requires.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        Self::count(layout);
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System` with this layout (every allocation above does).
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: as for `dealloc`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

fn matrix(rows: usize, cols: usize, seed: usize) -> Vec<f32> {
    (0..rows * cols)
        .map(|i| ((i * 7 + seed * 13) % 17) as f32 * 0.25 - 2.0)
        .collect()
}

fn product(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
    let mut c = vec![0.0f32; m * n];
    for i in 0..m {
        for j in 0..n {
            c[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
        }
    }
    c
}

/// One product on flex: its output, and how many allocations of the output's size it made.
fn flex_product(m: usize, k: usize, n: usize) -> (Vec<f32>, Vec<f32>, usize) {
    let device = Device::flex();
    let (a, b) = (matrix(m, k, 1), matrix(k, n, 2));
    let ta = Tensor::<2>::from_data(TensorData::new(a.clone(), [m, k]), &device);
    let tb = Tensor::<2>::from_data(TensorData::new(b.clone(), [k, n]), &device);
    SEEN.store(0, Ordering::Relaxed);
    WATCHED.store(m * n * size_of::<f32>(), Ordering::Relaxed);
    let tc = ta.matmul(tb);
    WATCHED.store(0, Ordering::Relaxed);
    let seen = SEEN.load(Ordering::Relaxed);
    let got = tc.into_data().try_to_vec::<f32>().expect("f32 output");
    (got, product(&a, &b, m, k, n), seen)
}

#[test]
fn a_matrix_products_output_is_allocated_once() {
    // 64 × 640 floats: 163 840 bytes, a whole number of 16-byte words, a size that neither
    // input has (24 576 and 245 760 bytes).
    let (got, want, seen) = flex_product(64, 96, 640);
    assert_eq!(
        seen, 1,
        "a [64 × 96] · [96 × 640] product made {seen} allocations of its output's size: burn-flex \
         without vendor/burn-flex's patch makes 2 (a zeroed Vec<u8>, then its 16-byte aligned copy)"
    );
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert!(
            (g - w).abs() <= 1e-4 * w.abs().max(1.0),
            "element {i}: {g} against {w}"
        );
    }
    // 3 × 5 floats, 60 bytes: not whole 16-byte words, so the patched path is not taken and the
    // product is still right.
    let (got, want, _) = flex_product(3, 5, 5);
    assert_eq!(got.len(), 15);
    for (g, w) in got.iter().zip(&want) {
        assert!((g - w).abs() <= 1e-5, "{g} against {w}");
    }
}
