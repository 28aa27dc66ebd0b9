//! `robot_proc`: one robot of a formation run. Started by `group_proc`, not by hand.

use anyhow::Context;
use clap::Parser;
use robot_proc::node::{self, Outcome};
use shared_types::child::RunContext;
use shared_types::scenario::Scenario;
use shared_types::services::RunPrefix;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// One robot of a formation run: reference, group layer and tracking layer, talking to
/// the plant and its neighbours over iceoryx2. `group_proc run` starts one per robot.
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// The resolved scenario file the supervisor wrote for this run.
    #[arg(long)]
    scenario: PathBuf,
    /// The run's service prefix.
    #[arg(long)]
    prefix: String,
    /// This robot's id.
    #[arg(long)]
    robot: u32,
    /// Exit when this process (the supervisor) is no longer our parent.
    #[arg(long)]
    supervisor_pid: Option<u32>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    shared_types::transport::quiet_logs();
    match run(&args) {
        Ok(Outcome::Finished) => ExitCode::SUCCESS,
        Ok(Outcome::Stopped) => ExitCode::from(3),
        Err(e) => {
            eprintln!("robot_proc {}: {e:#}", args.robot);
            ExitCode::FAILURE
        }
    }
}

fn run(args: &Args) -> anyhow::Result<Outcome> {
    shared_types::child::die_with_parent(args.supervisor_pid);
    let path = args.scenario.display().to_string();
    let text =
        std::fs::read_to_string(&args.scenario).with_context(|| format!("cannot read {path}"))?;
    let scenario = Scenario::from_toml(&text, &path)?;
    let ctx = RunContext {
        prefix: RunPrefix::new(&args.prefix)?,
        supervisor_pid: args.supervisor_pid,
        run_dir: args.scenario.parent().map(Path::to_path_buf),
    };
    Ok(node::run(&scenario, &ctx, args.robot)?)
}
