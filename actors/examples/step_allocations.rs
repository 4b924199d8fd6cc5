//! Diagnostic: heap allocations per control step of the built-in robots (a pendulum, the legged ones), in steady state.
//!
//! Counts every allocation the process makes (a counting global allocator) over 500 steps
//! of 16 environments at a zero action, after 100 steps of warm-up, on one thread and on
//! two. Steps that reset an episode allocate the new episode's command and reward state.
//!
//! `cargo run --release -p rwm-actors --example step_allocations`

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

use rwm_actors::{robot_by_name, Robot, StepBatch};

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static BYTES: AtomicU64 = AtomicU64::new(0);

// SAFETY: every call goes to the system allocator unchanged; the counters are atomics.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(layout.size() as u64, Ordering::Relaxed);
        // SAFETY: forwarded with the caller's layout.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded with the caller's pointer and layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(new_size as u64, Ordering::Relaxed);
        // SAFETY: forwarded with the caller's pointer, layout and size.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let (envs, warm, steps) = (16, 100, 500);
    for robot in ["pendulum", "anymal", "g1"] {
        for threads in [1, 2] {
            let mut env = robot_by_name(robot, None, envs, 1)?;
            env.set_threads(threads);
            let act = env.info().layouts.action.dim;
            let zero = vec![0.0; envs * act];
            let mut batch = StepBatch::new(&env.info().layouts);
            let mut resets = 0;
            for _ in 0..warm {
                batch.clear();
                env.step(&zero, &mut batch)?;
            }
            let (a0, b0) = (ALLOCATIONS.load(Ordering::Relaxed), BYTES.load(Ordering::Relaxed));
            for _ in 0..steps {
                batch.clear();
                env.step(&zero, &mut batch)?;
                resets += (0..envs).filter(|&e| batch.get(e).is_some_and(|r| r.terminated || r.truncated)).count();
            }
            let (a, b) = (ALLOCATIONS.load(Ordering::Relaxed) - a0, BYTES.load(Ordering::Relaxed) - b0);
            println!(
                "{robot:7} {threads} thread(s): {:.2} allocations and {:.0} bytes per step of {envs} environments ({resets} episode resets in {steps} steps)",
                a as f64 / steps as f64,
                b as f64 / steps as f64
            );
        }
    }
    Ok(())
}
