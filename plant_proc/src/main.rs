//! `plant_proc`: the plant simulator of a formation run. Started by `group_proc`.

use clap::Parser;
use plant_proc::node;
use shared_types::child::ChildArgs;
use shared_types::log::Identity;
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
    args.run.init_log(Identity::process("plant_proc"));
    tracing::debug!(prefix = %args.run.prefix, "started");
    let outcome = args
        .run
        .load()
        .map_err(anyhow::Error::from)
        .and_then(|(scenario, ctx)| Ok(node::run(&scenario, &ctx)?));
    match outcome {
        Ok(o) => {
            tracing::debug!("exiting: {o}");
            o.exit_code()
        }
        Err(e) => {
            tracing::error!("{}", shared_types::child::explain(e.as_ref()));
            tracing::debug!("exiting: failed (exit 1)");
            ExitCode::FAILURE
        }
    }
}
