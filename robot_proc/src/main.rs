//! `robot_proc`: one robot of a formation run. Started by `group_proc`, not by hand.

use clap::Parser;
use robot_proc::node;
use shared_types::child::ChildArgs;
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
    let outcome = args
        .run
        .load()
        .map_err(anyhow::Error::from)
        .and_then(|(scenario, ctx)| Ok(node::run(&scenario, &ctx, args.robot)?));
    match outcome {
        Ok(o) => o.exit_code(),
        Err(e) => {
            eprintln!(
                "robot_proc {}: {}",
                args.robot,
                shared_types::child::explain(e.as_ref())
            );
            ExitCode::FAILURE
        }
    }
}
