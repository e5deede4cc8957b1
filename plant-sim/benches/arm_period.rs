//! One simulated control period of the 3-DOF arm (the Faraman-AT2 stand-in): the
//! drive's `advance` over 1 ms, i.e. all integrator substeps (10 at the preset's 0.1 ms),
//! each a kinematics pass, one RNEA, the mass matrix, a 3×3 Cholesky solve and the
//! friction solver. A lockstep pair at 50 000 cycles/s leaves 20 µs per cycle for
//! everything; the plant's share should be well under 10 µs.
//!
//! `cargo bench -p plant-sim --bench arm_period`

use std::hint::black_box;

use config::{Preset, Source};
use criterion::{Criterion, criterion_group, criterion_main};
use hal::{DriveDevice, MAX_AXES};
use plant_sim::SimPlant;
use plant_sim::arm::Arm;

fn preset() -> Preset {
    let source = Source::embedded("faraman-at2").expect("embedded preset");
    config::load(&source, &[]).unwrap_or_else(|e| panic!("{e}"))
}

/// A PD command with gravity hold that keeps the arm sweeping ±10° about home, through
/// stick and slip, like the closed loop does.
struct Driver {
    home: [f64; 3],
    gravity_hold: [f64; 3],
    t: f64,
}

impl Driver {
    fn command(&mut self, plant: &SimPlant) -> [f64; MAX_AXES] {
        let (mut q, mut v) = ([0.0; MAX_AXES], [0.0; MAX_AXES]);
        plant.position(&mut q);
        plant.velocity(&mut v);
        let target = 0.1745 * (1.2566 * self.t).sin();
        self.t += 1e-3;
        let mut u = [0.0; MAX_AXES];
        for i in 0..3 {
            u[i] = self.gravity_hold[i] + 4.0 * (self.home[i] + target - q[i]) - 0.2 * v[i];
        }
        u
    }
}

fn bench(c: &mut Criterion) {
    let p = preset();
    let home = [
        p.trajectory.home[0],
        p.trajectory.home[1],
        p.trajectory.home[2],
    ];
    let arm = Arm::new(
        &p.plant.model,
        [
            p.plant.friction[0],
            p.plant.friction[1],
            p.plant.friction[2],
        ],
        home,
    )
    .expect("rrr-arm");
    let m = arm.model();
    let g = m
        .gravity_torque(&m.kinematics(&home.into()))
        .component_div(&m.gear());
    let mut driver = Driver {
        home,
        gravity_hold: [g[0], g[1], g[2]],
        t: 0.0,
    };
    let mut plant = SimPlant::from_preset(&p).expect("simulated plant");
    plant.configure(&p.drive_config()).expect("configure");
    let period_ns = (p.controller.period_s * 1e9).round() as u64;
    let mut at = 0u64;
    let mut counts = [0u32; 3];
    let mut group = c.benchmark_group("arm_period");
    // One control period as the drive server runs it: write the command at `at`, read
    // the counts a period later (the world integrated in between).
    group.bench_function("advance_1ms", |b| {
        b.iter(|| {
            let u = driver.command(&plant);
            let w = plant.write(black_box(&u[..3]), at).expect("write");
            at += period_ns;
            plant.read(&mut counts, at).expect("read");
            black_box((w, counts))
        });
    });
    let mut arm = arm;
    let torque = [g[0], g[1] + 0.3, g[2]];
    group.bench_function("one_substep", |b| {
        b.iter(|| arm.step(black_box(&torque), black_box(1e-4)));
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
