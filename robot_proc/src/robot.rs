//! One robot's whole control stack for one tick, in the order of model.md §16.
//!
//! [`Robot`] is pure: it takes the plant state of tick k and the peer messages the
//! transport handed over, and returns the command, the peer message and the telemetry of
//! tick k. The process ([`crate::node`]) and the in-process engine of the supervisor both
//! drive this same code, which is why their runs agree bit for bit.

use crate::consensus::{Governor, GovernorState, HeadingRef, TrackRef};
use crate::dynamic::{Command, Dynamic};
use crate::estimator::{Estimator, History};
use crate::feedback::FormationFeedback;
use crate::kinematic::{Kinematic, KinematicDemand, KinematicGains};
use crate::links::{Delivered, Inbox, LinkModel, Rejection};
use crate::reference::{RefSample, Reference};
use crate::structure::{slot, slot_rate};
use crate::timesync::{ClockSync, HardwareClock};
use shared_types::geometry::{Vec2, Xi};
use shared_types::messages::{
    Echo, PeerMessage, PlantState, RobotTelemetry, VelocityCommand, COMMAND_INVALID,
    LIMITED_LINEAR, REJOINING, STARTED, TELEMETRY_INVALID_COMMAND, TELEMETRY_STARTED, WATCHDOG,
};
use shared_types::scenario::{ControlMode, Scenario};
use shared_types::MAX_ROBOTS;

/// A robot that cannot be built from the scenario.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// The scenario has no robot with this id; check `--robot` against `[[robots]]`.
    #[error("the scenario has no robot {0}")]
    UnknownRobot(u32),
}

/// What one tick of a robot produces.
#[derive(Debug, Clone, Copy)]
pub struct TickOutput {
    /// For the base.
    pub cmd: VelocityCommand,
    /// For the neighbours (none while a restarted robot waits for its neighbours'
    /// estimates: it has nothing to tell them yet).
    pub peer: Option<PeerMessage>,
    /// For the supervisor.
    pub telemetry: RobotTelemetry,
}

/// The memory that starts with the first tick the robot sees (so a restarted process
/// starts from the plant's state).
#[derive(Debug, Clone)]
struct Running {
    xi: Xi,
    history: History,
    governor: GovernorState,
    heading: HeadingRef,
    gains: KinematicGains,
    dynamic: Dynamic,
}

/// One robot: its parameters and its state between ticks.
#[derive(Debug, Clone)]
pub struct Robot {
    id: u32,
    mode: ControlMode,
    dt: f64,
    t_start: f64,
    f: Vec2,
    compensation: bool,
    hold_speed: f64,
    reference: Reference,
    estimator: Estimator,
    governor: Governor,
    kinematic: Kinematic,
    dynamic: Dynamic,
    clock: HardwareClock,
    sync: ClockSync,
    inbox: Inbox,
    /// Formation feedback, when κ > 0 and the group layer runs.
    feedback: Option<FormationFeedback>,
    started: bool,
    running: Option<Running>,
    /// The last tick stepped.
    last_tick: Option<u64>,
    /// The tick at which the test hook [`POISON_VAR`] makes this robot's estimate NaN.
    poison_at: Option<u64>,
}

/// A test hook: with `FORMATION_TEST_POISON=<robot>@<tick>` in the environment, that
/// robot's estimate ξ becomes NaN at that tick, as a diverged controller's would. No
/// valid scenario makes a controller diverge (the validator's stability bounds see to
/// that), yet the runtime's answer to one — a zero command marked invalid, an event, the
/// run going on — must be tested end to end, in process and as processes alike (the
/// supervisor's environment reaches every child). Never set outside tests.
pub const POISON_VAR: &str = "FORMATION_TEST_POISON";

/// The tick [`POISON_VAR`] names for robot `id`, if any.
fn poison_tick(id: u32) -> Option<u64> {
    let value = std::env::var(POISON_VAR).ok()?;
    let (robot, tick) = value.split_once('@')?;
    (robot.trim().parse::<u32>().ok()? == id).then_some(())?;
    tick.trim().parse().ok()
}

impl Robot {
    /// Robot `id` of `scenario`.
    pub fn new(scenario: &Scenario, id: u32) -> Result<Self, RobotError> {
        let spec = scenario.robot(id).ok_or(RobotError::UnknownRobot(id))?;
        let g = &scenario.gains;
        let base = scenario.base_of(id);
        let links = &scenario.links;
        let sync = &scenario.sync;
        Ok(Self {
            id,
            mode: scenario.control,
            dt: scenario.dt_s,
            t_start: scenario.t_start_s,
            f: Vec2::new(scenario.slot(id)[0], scenario.slot(id)[1]),
            compensation: links.compensation,
            hold_speed: g.hold_speed_mps,
            reference: Reference::new(&scenario.trajectory),
            estimator: Estimator { gamma: g.gamma },
            governor: Governor {
                alpha: g.alpha,
                k_ij: g.k_ij,
                u_max: 0.8 * base.v_max_mps,
            },
            kinematic: Kinematic {
                zeta: g.zeta,
                g: g.g,
            },
            dynamic: Dynamic::new(g.k_v, g.k_w, base.model()),
            clock: HardwareClock {
                offset_s: spec.clock_offset_s,
                drift: spec.clock_drift_ppm * 1e-6,
            },
            sync: ClockSync::new(
                sync.enabled,
                sync.clock_reference == Some(id),
                sync.kappa_s,
                MAX_ROBOTS,
            ),
            inbox: Inbox::new(
                id,
                &scenario
                    .neighbours(id)
                    .into_iter()
                    .map(|j| {
                        let l = scenario.link_model(j, id);
                        let model = LinkModel {
                            delay_ticks: l.delay_ticks,
                            jitter_ticks: l.jitter_ticks,
                            loss: l.loss,
                            timeout_s: l.timeout_s,
                        };
                        (j, model)
                    })
                    .collect::<Vec<_>>(),
                links.timeout_s,
                scenario.seed,
            ),
            feedback: (g.kappa > 0.0 && scenario.control == ControlMode::Full)
                .then(|| FormationFeedback::new(g.kappa, g.gamma, links.timeout_s)),
            started: false,
            running: None,
            last_tick: None,
            poison_at: poison_tick(id),
        })
    }

    /// The robot's id.
    pub fn id(&self) -> u32 {
        self.id
    }

    /// Messages refused so far (malformed, unknown sender, from the future).
    pub fn rejected_messages(&self) -> u64 {
        self.inbox.rejected()
    }

    /// Hands over a neighbour's message (at any time before the tick it is due).
    pub fn accept(&mut self, msg: PeerMessage, now_tick: u64) -> Result<(), Rejection> {
        self.inbox.accept(msg, now_tick)
    }

    /// One tick k: model.md §16 steps 1–8.
    pub fn step(&mut self, state: &PlantState) -> TickOutput {
        let dt = self.dt;
        let k = state.tick;
        // Cut off from the plant (across hosts: a link outage) long enough for its
        // watchdog to brake the base: the robot's own state is stale and it stands
        // behind its slot, so it rejoins the group as a restarted process does.
        if self.last_tick.is_some_and(|l| k > l + 1) && state.flags & WATCHDOG != 0 {
            self.running = None;
        }
        self.last_tick = Some(k);
        // 1. own clocks, then the messages due at k, stamped on delivery
        let clock = self.clock.read(state.t_s);
        let tau = self.sync.tau(clock);
        let (me, sync, feedback) = (self.id, &mut self.sync, &mut self.feedback);
        self.inbox.deliver(k, clock, tau, |d| {
            sync.observe(me, &d.msg, d.arrival_clock_s);
            if let Some(f) = feedback.as_mut() {
                f.merge(&d.msg);
            }
        });
        // 2. link liveness, then the clock-sync step (it takes effect next tick)
        let heard: Vec<Delivered> = self.inbox.live(clock).copied().collect();
        let links_alive = heard
            .iter()
            .fold(0u64, |bits, d| bits | 1 << (d.msg.from - 1));
        let offsets: Vec<(u32, f64)> = heard.iter().map(|d| (d.msg.from, d.msg.offset_s)).collect();
        self.sync.step(&offsets, dt);
        let live = if self.mode == ControlMode::Full {
            heard
        } else {
            Vec::new()
        };
        // 3. start check
        self.started |= tau >= self.t_start;
        // A restarted process (first tick > 0) with neighbours rejoins from their
        // estimates; until the first of them arrives it holds its base still.
        if self.running.is_none()
            && k > 0
            && self.mode == ControlMode::Full
            && self.inbox.has_links()
        {
            if live.is_empty() {
                return self.waiting(state, clock, tau, links_alive);
            }
            self.rejoin(state, tau, &live);
        }
        // 4. reference, at τ_i − t_start, or at the virtual time λ_i with formation feedback
        let (ref_time, lambda_dot, r) = match &self.feedback {
            Some(f) => {
                let rate = f.rate(self.started, tau, &live);
                let mut r = self.reference.sample(f.lambda);
                r.xi_dot = r.xi_dot.scale(rate);
                r.v *= rate;
                (f.lambda, rate, r)
            }
            None => (
                tau - self.t_start,
                1.0,
                self.reference.sample(tau - self.t_start),
            ),
        };

        let pos = Vec2::new(state.x, state.y);
        let run = self.running.get_or_insert_with(|| {
            let xi = r.xi;
            Running {
                xi,
                history: History::new(self.inbox.timeout_s(), dt, xi),
                governor: GovernorState::at(slot(&xi, &self.f)),
                heading: HeadingRef::new(state.theta),
                gains: KinematicGains::default(),
                dynamic: self.dynamic,
            }
        });

        if self.poison_at == Some(k) {
            run.xi = Xi::new(f64::NAN, f64::NAN, f64::NAN);
        }
        let limited = state.flags & LIMITED_LINEAR != 0;
        // 5–7, by control mode
        let (own_slot, target, track, uk, cmd, xi_dot, e, u) = match self.mode {
            ControlMode::Full => {
                let neighbours: Vec<Xi> = live
                    .iter()
                    .map(|d| {
                        let xj = Xi::from_array(d.msg.xi);
                        if self.compensation {
                            let age = (tau - d.msg.tau_s).clamp(0.0, self.inbox.timeout_s());
                            run.history.compensate(&xj, age / dt)
                        } else {
                            xj
                        }
                    })
                    .collect();
                let xi_dot = self.estimator.rate(&run.xi, &r, &neighbours);
                let s = slot(&run.xi, &self.f);
                let s_rate = slot_rate(&run.xi, &xi_dot, &self.f);
                let e = pos - s;
                // a neighbour that is still driving back to its slot is not waited for
                let e_hat: Vec<Vec2> = live
                    .iter()
                    .filter(|d| d.msg.flags & REJOINING == 0)
                    .map(|d| Vec2::new(d.msg.e[0], d.msg.e[1]))
                    .collect();
                let u = if run.governor.returning {
                    self.governor.returning(&mut run.governor, &e, &s, &s_rate)
                } else {
                    self.governor
                        .velocity(&mut run.governor, &e, &e_hat, &s, &s_rate, limited)
                };
                let track = run
                    .heading
                    .step(&u, s_rate.norm(), run.xi.theta, self.hold_speed, dt);
                let target = run.governor.p;
                let (uk, cmd) = track_with(&self.kinematic, run, &pos, state, &target, &track, dt);
                (s, target, track, uk, cmd, xi_dot, e, u)
            }
            // L2 on the robot's own clock-based slot, without neighbours
            ControlMode::TrackingOnly | ControlMode::Feedforward => {
                let (s, s_rate) = own_slot(&r, &self.f);
                run.xi = r.xi;
                run.governor.p = s;
                let track =
                    run.heading
                        .step(&s_rate, s_rate.norm(), r.xi.theta, self.hold_speed, dt);
                let (uk, cmd) = if self.mode == ControlMode::TrackingOnly {
                    track_with(&self.kinematic, run, &pos, state, &s, &track, dt)
                } else {
                    // the slot's velocities through the inverse model, no feedback
                    let uk = KinematicDemand {
                        v: track.v,
                        w: track.omega,
                    };
                    (uk, run.dynamic.feedforward(uk, dt))
                };
                (s, s, track, uk, cmd, r.xi_dot, pos - s, s_rate)
            }
        };

        // 7. messages of tick k
        let mut peer = PeerMessage::empty(self.id);
        peer.tick = k;
        peer.flags = if self.started { STARTED } else { 0 }
            | if run.governor.returning { REJOINING } else { 0 };
        peer.clock_s = clock;
        peer.tau_s = tau;
        peer.offset_s = self.sync.correction_s();
        peer.xi = run.xi.to_array();
        peer.xi_dot = xi_dot.to_array();
        peer.e = [e.x, e.y];
        peer.lambda_s = ref_time;
        peer.lambda_dot = lambda_dot;
        if let Some(f) = self.feedback.as_mut() {
            f.refresh_own(self.id, tau, e.norm());
            peer.errors = *f.table();
        }
        for j in 1..=MAX_ROBOTS as u32 {
            if let Some(d) = self.inbox.newest(j) {
                peer.echoes[j as usize - 1] = Echo {
                    valid: 1,
                    reserved: 0,
                    sent_clock_s: d.msg.clock_s,
                    received_clock_s: d.arrival_clock_s,
                };
            }
        }
        let cmd = safe_command(k, self.id, cmd);
        let telemetry = RobotTelemetry {
            links_alive,
            tick: k,
            robot: self.id,
            flags: if self.started { TELEMETRY_STARTED } else { 0 }
                | if cmd.flags & COMMAND_INVALID != 0 {
                    TELEMETRY_INVALID_COMMAND
                } else {
                    0
                },
            clock_s: clock,
            tau_s: tau,
            lambda_s: ref_time,
            x_ref: target.x,
            y_ref: target.y,
            theta_ref: track.theta,
            u_kv: uk.v,
            u_kw: uk.w,
            u_v: cmd.u_v,
            u_w: cmd.u_w,
            xi: run.xi.to_array(),
            slot: [own_slot.x, own_slot.y],
            rejected_messages: self.inbox.rejected(),
            links: self.inbox.stats(),
        };

        // 8. advance the integrators
        if self.mode == ControlMode::Full {
            run.governor.p += u * dt;
            run.xi = run.xi.add_wrapped(&xi_dot.scale(dt));
            run.history.push(run.xi);
        }
        if let Some(f) = self.feedback.as_mut() {
            f.lambda += dt * lambda_dot;
        }
        TickOutput {
            cmd,
            peer: Some(peer),
            telemetry,
        }
    }

    /// Joins a running group: ξ_i from the neighbours' newest estimates (brought to now
    /// by their age and rate), λ_i likewise, p_i where the robot stands, θ_r(−1) its
    /// heading, u_k(−1) its measured velocities (so the first command has no step).
    /// Until it is back on its slot the robot drives there on its own and tells its
    /// neighbours so ([`REJOINING`]): they do not slow down for a robot that is a metre
    /// away because it was dead (with the coupling on, k·e of a metre sets the whole
    /// group rushing and, with the bases at their limits, oscillating).
    fn rejoin(&mut self, state: &PlantState, tau: f64, live: &[Delivered]) {
        let timeout = self.inbox.timeout_s();
        let now = |d: &Delivered| {
            let age = (tau - d.msg.tau_s).clamp(0.0, timeout);
            Xi::from_array(d.msg.xi).add_wrapped(&Xi::from_array(d.msg.xi_dot).scale(age))
        };
        let first = now(&live[0]);
        let mean_offset = live
            .iter()
            .map(|d| now(d).diff(&first))
            .fold(Xi::default(), |a, b| a.plus(&b))
            .scale(1.0 / live.len() as f64);
        let xi = first.add_wrapped(&mean_offset);
        if let Some(f) = self.feedback.as_mut() {
            let lambda: f64 = live
                .iter()
                .map(|d| {
                    d.msg.lambda_s + (tau - d.msg.tau_s).clamp(0.0, timeout) * d.msg.lambda_dot
                })
                .sum();
            f.lambda = lambda / live.len() as f64;
        }
        let mut dynamic = self.dynamic;
        dynamic.prev = KinematicDemand {
            v: state.v,
            w: state.omega,
        };
        self.running = Some(Running {
            xi,
            history: History::new(timeout, self.dt, xi),
            governor: GovernorState::returning_from(Vec2::new(state.x, state.y)),
            heading: HeadingRef::new(state.theta),
            gains: KinematicGains::default(),
            dynamic,
        });
    }

    /// The output of a tick spent waiting to rejoin: a zero command, no peer message.
    fn waiting(&self, state: &PlantState, clock: f64, tau: f64, links_alive: u64) -> TickOutput {
        TickOutput {
            cmd: VelocityCommand {
                tick: state.tick,
                robot: self.id,
                flags: 0,
                u_v: 0.0,
                u_w: 0.0,
                sent_ns: 0,
            },
            peer: None,
            telemetry: RobotTelemetry {
                tick: state.tick,
                robot: self.id,
                flags: if self.started { TELEMETRY_STARTED } else { 0 },
                clock_s: clock,
                tau_s: tau,
                lambda_s: tau - self.t_start,
                x_ref: state.x,
                y_ref: state.y,
                theta_ref: state.theta,
                u_kv: 0.0,
                u_kw: 0.0,
                u_v: 0.0,
                u_w: 0.0,
                xi: [state.x, state.y, state.theta],
                slot: [state.x, state.y],
                rejected_messages: self.inbox.rejected(),
                links_alive,
                links: self.inbox.stats(),
            },
        }
    }
}

/// Robot `id`'s command of tick `k`: the controller's, or, when either value is not
/// finite (an unstable gain, a model far from the base), a zero command marked
/// [`COMMAND_INVALID`]. The plant refuses non-finite commands, and in lockstep it waits
/// for every robot's command, so passing NaN on would stop the whole group; a zero
/// command brakes this base, keeps the run going and is recorded as an event.
pub fn safe_command(k: u64, id: u32, cmd: Command) -> VelocityCommand {
    let finite = cmd.v.is_finite() && cmd.w.is_finite();
    VelocityCommand {
        tick: k,
        robot: id,
        flags: if finite { 0 } else { COMMAND_INVALID },
        u_v: if finite { cmd.v } else { 0.0 },
        u_w: if finite { cmd.w } else { 0.0 },
        sent_ns: 0,
    }
}

/// The slot and its rate from the reference alone (tracking-only, feed-forward).
fn own_slot(r: &RefSample, f: &Vec2) -> (Vec2, Vec2) {
    (slot(&r.xi, f), slot_rate(&r.xi, &r.xi_dot, f))
}

/// L2 on a reference point: kinematic gains (held while the slot stands), kinematic
/// demand, dynamic command.
fn track_with(
    kinematic: &Kinematic,
    run: &mut Running,
    pos: &Vec2,
    state: &PlantState,
    target: &Vec2,
    track: &TrackRef,
    dt: f64,
) -> (KinematicDemand, Command) {
    if track.moving {
        run.gains = kinematic.gains(track);
    }
    let uk = kinematic.demand(pos, state.theta, target, track, &run.gains);
    let cmd = run.dynamic.command(uk, state.v, state.omega, dt);
    (uk, cmd)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_non_finite_command_becomes_a_zero_command_marked_invalid() {
        let ok = safe_command(7, 2, Command { v: 0.1, w: -0.2 });
        assert_eq!((ok.tick, ok.robot, ok.flags), (7, 2, 0));
        assert_eq!((ok.u_v, ok.u_w), (0.1, -0.2));
        for bad in [
            Command {
                v: f64::NAN,
                w: 0.1,
            },
            Command {
                v: 0.1,
                w: f64::INFINITY,
            },
        ] {
            let c = safe_command(7, 2, bad);
            assert_eq!(c.flags, COMMAND_INVALID);
            assert_eq!((c.u_v, c.u_w), (0.0, 0.0));
        }
    }
}
