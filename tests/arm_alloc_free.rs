//! The 3-DOF arm's control cycle allocates nothing: the in-process controller on the
//! Faraman-AT2 stand-in (RNEA, mass matrix, Cholesky and friction solver on every
//! substep) under a counting global allocator, armed per thread.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use config::Source;
use controller::cycle::{Controller, NoClock};
use hal::InProcess;
use plant_sim::SimPlant;

struct Counting;

thread_local! {
    // Per thread: tests run in parallel, and each counts only its own allocations.
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    if ARMED.with(Cell::get) {
        COUNT.with(|c| c.set(c.get() + 1));
    }
}

/// Allocations `f` makes on this thread.
fn count<R>(f: impl FnOnce() -> R) -> (u64, R) {
    let before = COUNT.with(Cell::get);
    ARMED.with(|a| a.set(true));
    let r = f();
    ARMED.with(|a| a.set(false));
    (COUNT.with(Cell::get) - before, r)
}

// SAFETY: every call is forwarded unchanged to the system allocator.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: the caller's contract is passed on unchanged.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn the_counter_sees_an_allocation() {
    let (n, v) = count(|| std::hint::black_box(vec![1u8; 64]));
    drop(v);
    assert!(n > 0);
}

#[test]
fn the_arm_cycle_allocates_nothing() {
    for law in ["tdc", "tdcge"] {
        let source = Source::embedded("faraman-at2").expect("embedded preset");
        let overrides = [
            format!("controller.law=\"{law}\""),
            "plant.noise_counts=0.5".to_owned(),
        ];
        let p = config::load(&source, &overrides).unwrap_or_else(|e| panic!("{e}"));
        let plant = SimPlant::from_preset(&p).expect("simulated plant");
        let mut ctl = Controller::new(&p, InProcess::new(plant, p.controller.period_s));
        ctl.start().expect("handshake");
        let (n, ok) = count(|| (0..5_000).all(|_| ctl.cycle(&NoClock).is_ok()));
        assert!(ok);
        assert_eq!(n, 0, "{law}: {n} allocations in 5 000 cycles");
    }
}
