//! The plant of a whole group: one base model per robot, its limits, its watchdog and
//! the scenario's actuator events, advanced one tick at a time (model.md §3, §13, §14, §16).
//!
//! Tick k: the plant offers every robot its state k, takes the commands of tick k,
//! then [`Plant::advance`] clamps them (setting `limited` for state k + 1), brakes robots
//! whose commands stopped, and integrates RK4 over dt. Pure: the process
//! ([`crate::node`]) and the supervisor's in-process engine drive this same code.

use crate::model::{BaseParams, BaseState};
use shared_types::messages::{
    PlantHeader, PlantRobotRecord, PlantState, PlantTelemetry, VelocityCommand, GONE,
    LIMITED_ANGULAR, LIMITED_LINEAR, NO_COMMAND, WATCHDOG,
};
use shared_types::scenario::{Event, Scenario};

/// A plant that cannot be built from the scenario.
#[derive(Debug, thiserror::Error)]
pub enum PlantError {
    /// The scenario does not say where robot `0` starts; the supervisor fills this in
    /// when it resolves a scenario, so run the plant through `group_proc`.
    #[error(
        "robot {0} has no initial state (run the plant through group_proc, which resolves it)"
    )]
    MissingInitial(u32),
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CommandRejection {
    /// No robot of the run has this id.
    #[error("command for unknown robot {0}")]
    UnknownRobot(u32),
    /// u_v or u_ω is NaN or infinite.
    #[error("command from robot {0} is not finite")]
    NotFinite(u32),
    /// The command answers another tick than the current one.
    #[error("command from robot {robot} for tick {tick}, the plant is at {now}")]
    WrongTick {
        /// Sender.
        robot: u32,
        /// The command's tick.
        tick: u64,
        /// The plant's tick.
        now: u64,
    },
    /// The command names another robot than the one whose service it came on.
    #[error("command for robot {robot} on robot {service}'s command service")]
    WrongService {
        /// The robot the command names.
        robot: u32,
        /// The robot whose service carried it.
        service: u32,
    },
}

#[derive(Debug, Clone)]
struct Base {
    id: u32,
    params: BaseParams,
    cmd_timeout_ticks: u64,
    state: BaseState,
    /// The command being held (zero-order hold), already clamped.
    applied: (f64, f64),
    last_cmd_tick: Option<u64>,
    /// The newest command taken since the last integration: (its tick, u_v, u_ω).
    pending: Option<(u64, f64, f64)>,
    flags: u32,
    /// Processes that have driven this base so far (see `PlantRobotRecord::incarnation`).
    incarnation: u32,
}

/// A scheduled change of who takes part, at the start of a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lifecycle {
    /// The robot's process is killed: from this tick on the plant neither serves nor
    /// waits for it (the supervisor kills the idle process at the barrier after it).
    Kill(u32),
    /// A fresh process takes the robot over from this tick (the supervisor starts it at
    /// the barrier before).
    Restart(u32),
}

/// Every robot's base.
#[derive(Debug, Clone)]
pub struct Plant {
    dt: f64,
    tick: u64,
    bases: Vec<Base>,
    events: Vec<(u64, Event)>,
    next_event: usize,
    lifecycle: Vec<(u64, Lifecycle)>,
    rejected: u64,
    /// Real time: a command that arrives late still applies (zero-order hold of the
    /// newest); in lockstep only the current tick's command is taken.
    late_commands: bool,
}

impl Plant {
    /// The plant of `scenario` at tick 0.
    pub fn new(scenario: &Scenario) -> Result<Self, PlantError> {
        let mut bases = Vec::new();
        for id in scenario.robot_ids() {
            let spec = scenario.robot(id).ok_or(PlantError::MissingInitial(id))?;
            let init = spec.initial.ok_or(PlantError::MissingInitial(id))?;
            let b = scenario.base_of(id);
            bases.push(Base {
                id,
                params: BaseParams {
                    sigma: b.sigma,
                    v_max: b.v_max_mps,
                    w_max: b.w_max_radps,
                    efficiency: b.efficiency,
                },
                cmd_timeout_ticks: (b.cmd_timeout_s / scenario.dt_s - 1e-9).ceil().max(1.0) as u64,
                state: BaseState {
                    x: init.x_m,
                    y: init.y_m,
                    theta: init.theta_deg.to_radians(),
                    v: init.v_mps,
                    omega: init.w_radps,
                },
                applied: (0.0, 0.0),
                last_cmd_tick: None,
                pending: None,
                flags: 0,
                incarnation: 1,
            });
        }
        let mut events: Vec<(u64, Event)> = Vec::new();
        let mut lifecycle: Vec<(u64, Lifecycle)> = Vec::new();
        for e in &scenario.events {
            let k = scenario.tick_of(e.t_s());
            match e {
                Event::Kill { robot, .. } => lifecycle.push((k, Lifecycle::Kill(*robot))),
                Event::Restart { robot, .. } => lifecycle.push((k, Lifecycle::Restart(*robot))),
                _ => events.push((k, e.clone())),
            }
        }
        events.sort_by_key(|(k, _)| *k);
        lifecycle.sort_by_key(|(k, _)| *k);
        Ok(Self {
            dt: scenario.dt_s,
            tick: 0,
            bases,
            events,
            next_event: 0,
            lifecycle,
            rejected: 0,
            late_commands: false,
        })
    }

    /// The scheduled kills and restarts at tick `k`.
    pub fn lifecycle_at(&self, k: u64) -> impl Iterator<Item = Lifecycle> + '_ {
        self.lifecycle
            .iter()
            .filter(move |(at, _)| *at == k)
            .map(|(_, l)| *l)
    }

    /// Whether the supervisor must act once tick `k`'s commands are in: a kill at k
    /// (its process is idle now), or a restart at k + 1 (its process must be ready).
    pub fn barrier_after(&self, k: u64) -> bool {
        self.lifecycle.iter().any(|(at, l)| match l {
            Lifecycle::Kill(_) => *at == k,
            Lifecycle::Restart(_) => *at == k + 1,
        })
    }

    /// Applies the scheduled kills and restarts of the current tick; returns them.
    pub fn begin_tick(&mut self) -> Vec<Lifecycle> {
        let now: Vec<Lifecycle> = self.lifecycle_at(self.tick).collect();
        for l in &now {
            match *l {
                Lifecycle::Kill(id) => self.set_gone(id, true),
                Lifecycle::Restart(id) => self.admit(id),
            }
        }
        now
    }

    /// Real-time mode: take late commands too (the newest applies).
    pub fn accept_late_commands(&mut self) {
        self.late_commands = true;
    }

    /// The current tick k.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Simulated time k·dt, s.
    pub fn t_s(&self) -> f64 {
        self.tick as f64 * self.dt
    }

    /// Robot ids in increasing order.
    pub fn robot_ids(&self) -> impl Iterator<Item = u32> + '_ {
        self.bases.iter().map(|b| b.id)
    }

    fn base_mut(&mut self, id: u32) -> Option<&mut Base> {
        self.bases.iter_mut().find(|b| b.id == id)
    }

    /// Robot `id`'s state at the current tick.
    pub fn state_of(&self, id: u32) -> Option<PlantState> {
        let b = self.bases.iter().find(|b| b.id == id)?;
        Some(PlantState {
            tick: self.tick,
            t_s: self.t_s(),
            robot: id,
            flags: b.flags,
            x: b.state.x,
            y: b.state.y,
            theta: b.state.theta,
            v: b.state.v,
            omega: b.state.omega,
        })
    }

    /// How many robot records a record of the plant carries: one per robot id up to
    /// the run's largest.
    pub fn record_len(&self) -> usize {
        self.robot_ids().max().map_or(0, |id| id as usize)
    }

    /// Every robot's state at the current tick, for the supervisor.
    pub fn telemetry(&self) -> PlantTelemetry {
        let mut t = PlantTelemetry::default();
        self.telemetry_into(&mut t);
        t
    }

    /// [`Plant::telemetry`] into `t`, in the room its records already have (the plant
    /// process fills one record every tick).
    pub fn telemetry_into(&self, t: &mut PlantTelemetry) {
        let records = &mut t.records;
        records.clear();
        records.resize(self.record_len(), PlantRobotRecord::default());
        for b in &self.bases {
            let fresh = b.pending.is_some_and(|(t, _, _)| t == self.tick);
            records[b.id as usize - 1] = PlantRobotRecord {
                flags: b.flags
                    | if fresh || b.flags & GONE != 0 {
                        0
                    } else {
                        NO_COMMAND
                    },
                incarnation: b.incarnation,
                x: b.state.x,
                y: b.state.y,
                theta: b.state.theta,
                v: b.state.v,
                omega: b.state.omega,
            };
        }
        t.head = PlantHeader {
            tick: self.tick,
            t_s: self.t_s(),
            robots: self.bases.len() as u32,
            stalls: 0,
            rejected_commands: self.rejected,
            deadline_misses: 0,
            cycle_p50_us: 0.0,
            cycle_p99_us: 0.0,
            cycle_max_us: 0.0,
            published_ns: 0,
        };
    }

    /// Takes a command that came on robot `service`'s command service: only robot
    /// `service`'s own command is taken from it. (Every process of the host can publish
    /// there; a command naming another robot would steer that robot's base.)
    pub fn command_on(
        &mut self,
        service: u32,
        cmd: &VelocityCommand,
    ) -> Result<(), CommandRejection> {
        if cmd.robot != service {
            self.rejected += 1;
            return Err(CommandRejection::WrongService {
                robot: cmd.robot,
                service,
            });
        }
        self.command(cmd)
    }

    /// Takes robot `cmd.robot`'s command for the current tick.
    pub fn command(&mut self, cmd: &VelocityCommand) -> Result<(), CommandRejection> {
        let now = self.tick;
        let verdict = if !cmd.u_v.is_finite() || !cmd.u_w.is_finite() {
            Err(CommandRejection::NotFinite(cmd.robot))
        } else if cmd.tick > now || (cmd.tick < now && !self.late_commands) {
            Err(CommandRejection::WrongTick {
                robot: cmd.robot,
                tick: cmd.tick,
                now,
            })
        } else {
            match self.base_mut(cmd.robot) {
                Some(b) => {
                    if b.pending.is_none_or(|(t, _, _)| cmd.tick >= t) {
                        b.pending = Some((cmd.tick, cmd.u_v, cmd.u_w));
                    }
                    Ok(())
                }
                None => Err(CommandRejection::UnknownRobot(cmd.robot)),
            }
        };
        if verdict.is_err() {
            self.rejected += 1;
        }
        verdict
    }

    /// Whether robot `id` has sent its command for the current tick.
    pub fn has_command(&self, id: u32) -> bool {
        let now = self.tick;
        self.bases
            .iter()
            .any(|b| b.id == id && b.pending.is_some_and(|(t, _, _)| t == now))
    }

    /// Marks robot `id` gone (killed) or back; a gone robot is not waited for.
    pub fn set_gone(&mut self, id: u32, gone: bool) {
        if let Some(b) = self.base_mut(id) {
            if gone {
                b.flags |= GONE;
            } else {
                b.flags &= !GONE;
            }
        }
    }

    /// A fresh process of robot `id` takes part from the current tick: no longer gone,
    /// and one incarnation further.
    pub fn admit(&mut self, id: u32) {
        self.set_gone(id, false);
        if let Some(b) = self.base_mut(id) {
            b.incarnation += 1;
        }
    }

    /// Whether robot `id` is gone.
    pub fn is_gone(&self, id: u32) -> bool {
        self.bases.iter().any(|b| b.id == id && b.flags & GONE != 0)
    }

    /// Commands refused so far.
    pub fn rejected_commands(&self) -> u64 {
        self.rejected
    }

    /// Applies the events due, clamps the commands, runs the watchdog, integrates one
    /// tick and moves to the next.
    pub fn advance(&mut self) {
        let k = self.tick;
        while let Some((at, event)) = self.events.get(self.next_event).cloned() {
            if at > k {
                break;
            }
            self.next_event += 1;
            if let Some(b) = self.base_mut(event.robot()) {
                match event {
                    Event::Efficiency { value, .. } => b.params.efficiency = value,
                    Event::VMax { value, .. } => b.params.v_max = value,
                    Event::Kill { .. } | Event::Restart { .. } => {}
                }
            }
        }
        let dt = self.dt;
        for b in &mut self.bases {
            let gone = b.flags & GONE;
            let mut flags = gone;
            if let Some((_, u_v, u_w)) = b.pending.take() {
                let c = b.params.clamp(u_v, u_w);
                b.applied = (c.u_v, c.u_w);
                b.last_cmd_tick = Some(k);
                if c.limited_v {
                    flags |= LIMITED_LINEAR;
                }
                if c.limited_w {
                    flags |= LIMITED_ANGULAR;
                }
            } else {
                // a base never commanded is silent since the run began: a late first
                // command (across hosts) is no watchdog event at tick 1
                let silent = b.last_cmd_tick.map_or(k, |last| k - last);
                if silent >= b.cmd_timeout_ticks {
                    b.applied = (0.0, 0.0);
                    flags |= WATCHDOG;
                }
            }
            b.flags = flags;
            b.state = b.params.step(&b.state, b.applied.0, b.applied.1, dt);
        }
        self.tick += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario() -> Scenario {
        let text = r#"
name = "t"
[trajectory]
kind = "line"
start_m = [0.0, 0.0]
heading_deg = 0.0
speed_mps = 0.1
length_m = 1.0
[[robots]]
id = 1
slot_m = [0.0, 0.0]
initial = { x_m = 0.0, y_m = 0.0 }
[[robots]]
id = 2
slot_m = [0.0, 0.5]
initial = { x_m = 0.0, y_m = 0.5 }
[[events]]
kind = "v-max"
t_s = 0.05
robot = 2
value = 0.05
"#;
        Scenario::from_toml(text, "t").unwrap()
    }

    fn cmd(robot: u32, tick: u64, u_v: f64) -> VelocityCommand {
        VelocityCommand {
            tick,
            robot,
            flags: 0,
            u_v,
            u_w: 0.0,
            sent_ns: 0,
        }
    }

    #[test]
    fn a_command_is_taken_only_from_its_own_robots_service() {
        let mut p = Plant::new(&scenario()).unwrap();
        // robot 2's command on robot 1's service: refused, counted, and not held
        assert_eq!(
            p.command_on(1, &cmd(2, 0, 0.3)),
            Err(CommandRejection::WrongService {
                robot: 2,
                service: 1
            })
        );
        assert_eq!(p.rejected_commands(), 1);
        assert!(!p.has_command(2));
        p.command_on(2, &cmd(2, 0, 0.3)).unwrap();
        assert!(p.has_command(2));
        assert_eq!(p.rejected_commands(), 1);
    }

    #[test]
    fn watchdog_brakes_a_robot_whose_commands_stop() {
        let mut p = Plant::new(&scenario()).unwrap();
        for k in 0..100 {
            p.command(&cmd(1, k, 0.3)).unwrap();
            p.command(&cmd(2, k, 0.3)).unwrap();
            p.advance();
        }
        let moving = p.state_of(1).unwrap().v;
        assert!(moving > 0.2);
        // robot 1 falls silent: the command is held for cmd_timeout (0.5 s), then (0, 0)
        for k in 100..149 {
            p.command(&cmd(2, k, 0.3)).unwrap();
            p.advance();
            assert_eq!(p.state_of(1).unwrap().flags & WATCHDOG, 0, "tick {k}");
        }
        assert!(p.state_of(1).unwrap().v > 0.2, "held command still drives");
        for k in 149..400 {
            p.command(&cmd(2, k, 0.3)).unwrap();
            p.advance();
        }
        let s = p.state_of(1).unwrap();
        assert_ne!(s.flags & WATCHDOG, 0);
        assert!(s.v.abs() < 1e-4, "braked to a stop: {}", s.v);
        assert!(p.state_of(2).unwrap().v > 0.04);
    }

    #[test]
    fn a_base_never_commanded_is_braked_only_after_the_timeout() {
        let mut p = Plant::new(&scenario()).unwrap();
        for k in 0..49 {
            p.command(&cmd(2, k, 0.3)).unwrap();
            p.advance();
            assert_eq!(p.state_of(1).unwrap().flags & WATCHDOG, 0, "tick {k}");
        }
        for k in 49..60 {
            p.command(&cmd(2, k, 0.3)).unwrap();
            p.advance();
        }
        assert_ne!(p.state_of(1).unwrap().flags & WATCHDOG, 0);
        assert_eq!(p.state_of(2).unwrap().flags & WATCHDOG, 0);
    }

    #[test]
    fn limits_and_events_act_at_their_tick() {
        let mut p = Plant::new(&scenario()).unwrap();
        for k in 0..5 {
            p.command(&cmd(1, k, 0.1)).unwrap();
            p.command(&cmd(2, k, 0.1)).unwrap();
            p.advance();
            assert_eq!(p.state_of(2).unwrap().flags & LIMITED_LINEAR, 0);
        }
        // from t = 0.05 s robot 2's v_max is 0.05
        p.command(&cmd(1, 5, 0.1)).unwrap();
        p.command(&cmd(2, 5, 0.1)).unwrap();
        p.advance();
        assert_ne!(p.state_of(2).unwrap().flags & LIMITED_LINEAR, 0);
        assert_eq!(p.state_of(1).unwrap().flags & LIMITED_LINEAR, 0);
    }

    #[test]
    fn scheduled_kills_and_restarts_take_effect_at_their_tick() {
        let mut s = scenario();
        s.events.push(Event::Kill {
            t_s: 0.02,
            robot: 1,
        });
        s.events.push(Event::Restart {
            t_s: 0.05,
            robot: 1,
        });
        let mut p = Plant::new(&s).unwrap();
        let mut barriers = Vec::new();
        for k in 0..8 {
            p.begin_tick();
            if !p.is_gone(1) {
                p.command(&cmd(1, k, 0.1)).unwrap();
            }
            p.command(&cmd(2, k, 0.1)).unwrap();
            assert_eq!(p.is_gone(1), (2..5).contains(&k), "tick {k}");
            if p.barrier_after(k) {
                barriers.push(k);
            }
            p.advance();
        }
        assert_eq!(barriers, vec![2, 4], "kill at 2, restart at 5");
    }

    #[test]
    fn a_zero_command_marked_invalid_is_taken_like_any_other() {
        // a robot whose controller diverged sends this; refusing it would leave the
        // lockstep plant waiting for that robot for ever
        let mut p = Plant::new(&scenario()).unwrap();
        let mut invalid = cmd(1, 0, 0.0);
        invalid.flags = shared_types::messages::COMMAND_INVALID;
        assert_eq!(p.command(&invalid), Ok(()));
        assert!(p.has_command(1));
        assert_eq!(p.rejected_commands(), 0);
    }

    #[test]
    fn malformed_commands_never_reach_a_base() {
        let mut p = Plant::new(&scenario()).unwrap();
        let mut nan = cmd(1, 0, 0.1);
        nan.u_w = f64::NAN;
        assert_eq!(p.command(&nan), Err(CommandRejection::NotFinite(1)));
        assert_eq!(
            p.command(&cmd(7, 0, 0.1)),
            Err(CommandRejection::UnknownRobot(7))
        );
        assert!(matches!(
            p.command(&cmd(1, 3, 0.1)),
            Err(CommandRejection::WrongTick { .. })
        ));
        assert!(!p.has_command(1));
        assert_eq!(p.rejected_commands(), 3);
        p.advance();
        assert!(p.state_of(1).unwrap().x.is_finite());
    }
}
