//! `predict_batch` allocates nothing per link once `out` has capacity (counting allocator).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use clamp_domain::link::{LinkQuery, Method, NodeBelief, predict_batch};
use nalgebra::{Matrix2, Vector2};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // Only this test's thread is counted: the harness's own threads may allocate meanwhile.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn predict_batch_is_allocation_free_per_link_for_every_method() {
    let node = |x: f64, y: f64| NodeBelief {
        mean: Vector2::new(x, y),
        covariance: Matrix2::new(0.05, 0.01, 0.01, 0.02),
        control: Vector2::new(0.5, 0.1),
        motion_noise: Matrix2::from_diagonal(&Vector2::new(0.04, 0.04)),
    };
    let queries: Vec<LinkQuery> = (0..20)
        .map(|i| LinkQuery {
            a: node(0.0, 0.0),
            b: node(f64::from(i) * 0.5, 1.0),
            cross_covariance: None,
            range: 5.0,
        })
        .collect();
    let mut out = Vec::with_capacity(queries.len());
    for method in [
        Method::Exact,
        Method::Paper { degree: 150 },
        Method::Series { degree: 150 },
        Method::MonteCarlo {
            samples: 1000,
            seed: 9,
        },
        Method::MeanDistance,
    ] {
        let before = ALLOCATIONS.load(Ordering::SeqCst);
        COUNTING.with(|c| c.set(true));
        predict_batch(&queries, method, &mut out);
        COUNTING.with(|c| c.set(false));
        let after = ALLOCATIONS.load(Ordering::SeqCst);
        assert_eq!(after - before, 0, "{method:?} allocated");
        assert_eq!(out.len(), queries.len());
    }
}
