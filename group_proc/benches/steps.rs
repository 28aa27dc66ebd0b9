//! Micro-benchmarks (criterion): one tick of one robot's whole control stack, and one
//! tick of the plant for a group of three. `cargo bench -p group_proc`.

use criterion::{criterion_group, criterion_main, Criterion};
use group_proc::running::scenarios;
use plant_proc::plant::Plant;
use robot_proc::robot::Robot;
use std::hint::black_box;

fn controller_step(c: &mut Criterion) {
    let s = scenarios::load("paper-circle").expect("embedded scenario");
    let mut plant = Plant::new(&s).expect("plant");
    let mut robot = Robot::new(&s, 2).expect("robot");
    // warm up into the cruise
    for _ in 0..500 {
        let out = robot.step(&plant.state_of(2).expect("robot 2"));
        let _ = plant.command(&out.cmd);
        for id in [1, 3] {
            let _ = plant.command(&shared_types::messages::VelocityCommand {
                robot: id,
                ..out.cmd
            });
        }
        plant.advance();
    }
    let state = plant.state_of(2).expect("robot 2");
    c.bench_function("robot step (L1 + L2, robot 2 of paper-circle)", |b| {
        b.iter(|| black_box(robot.step(black_box(&state))))
    });
}

fn plant_step(c: &mut Criterion) {
    let s = scenarios::load("paper-circle").expect("embedded scenario");
    let mut plant = Plant::new(&s).expect("plant");
    c.bench_function("plant step (3 bases, RK4)", |b| {
        b.iter(|| {
            for id in 1..=3 {
                let cmd = shared_types::messages::VelocityCommand {
                    tick: plant.tick(),
                    robot: id,
                    flags: 0,
                    u_v: 0.1,
                    u_w: 0.05,
                    sent_ns: 0,
                };
                let _ = plant.command(&cmd);
            }
            plant.advance();
            black_box(plant.telemetry().head.tick)
        })
    });
}

criterion_group!(benches, controller_step, plant_step);
criterion_main!(benches);
