//! `robot_proc`: one robot of a formation run. Started by `group_proc`, not by hand.

use clap::Parser;
use robot_proc::node;
use shared_types::child::ChildArgs;
use shared_types::log::Identity;
use std::process::ExitCode;

/// One robot of a formation run: reference, group layer and tracking layer, talking to
/// the plant and its neighbours over iceoryx2. `group_proc run` starts one per robot.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    #[command(flatten)]
    run: ChildArgs,
    /// This robot's id.
    #[arg(long)]
    robot: u32,
}

fn main() -> ExitCode {
    let args = Args::parse();
    shared_types::transport::quiet_logs();
    args.run.init_log(Identity::robot(args.robot));
    tracing::debug!(prefix = %args.run.prefix, "started");
    let outcome = args
        .run
        .load()
        .map_err(anyhow::Error::from)
        .and_then(|(scenario, ctx)| Ok(node::run(&scenario, &ctx, args.robot)?));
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
