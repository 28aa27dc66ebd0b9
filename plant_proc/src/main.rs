//! `plant_proc`: the plant simulator of a formation run. Started by `group_proc`.

use clap::Parser;
use plant_proc::node;
use shared_types::child::ChildArgs;
use std::process::ExitCode;

/// The plant simulator of a formation run: every robot's base (RK4, limits, watchdog,
/// actuator faults), and in lockstep the run's clock. `group_proc run` starts it.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    #[command(flatten)]
    run: ChildArgs,
}

fn main() -> ExitCode {
    let args = Args::parse();
    shared_types::transport::quiet_logs();
    let outcome = args
        .run
        .load()
        .map_err(anyhow::Error::from)
        .and_then(|(scenario, ctx)| Ok(node::run(&scenario, &ctx)?));
    match outcome {
        Ok(o) => o.exit_code(),
        Err(e) => {
            eprintln!("plant_proc: {}", shared_types::child::explain(e.as_ref()));
            ExitCode::FAILURE
        }
    }
}
