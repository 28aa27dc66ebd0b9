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
    Echo, LinkStats, PeerEntry, PeerHeader, PeerMessage, PeerView, PlantState, RobotTelemetry,
    TelemetryHeader, VelocityCommand, COMMAND_INVALID, LIMITED_ANGULAR, LIMITED_LINEAR, REJOINING,
    STARTED, TELEMETRY_INVALID_COMMAND, TELEMETRY_STARTED, WATCHDOG,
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
#[derive(Debug, Clone)]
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

/// The laws of the two layers and the fixed numbers they need (model.md §5–§10). Kept
/// apart from the robot's changing state so that a layer can read them while it updates
/// [`Running`].
#[derive(Debug, Clone)]
struct Laws {
    dt: f64,
    /// The slot f_i in the structure frame, m.
    f: Vec2,
    compensation: bool,
    hold_speed: f64,
    link_timeout_s: f64,
    estimator: Estimator,
    governor: Governor,
    kinematic: Kinematic,
}

/// What robot i hears at tick k (model.md §16 steps 1–2).
#[derive(Debug, Clone)]
struct Heard {
    /// The hardware clock c_i, s.
    clock: f64,
    /// The synchronized clock τ_i, s.
    tau: f64,
    /// Bit j − 1: the link j → i is alive.
    links_alive: u64,
    /// The live neighbours' newest messages; empty unless the group layer runs.
    live: Vec<Delivered>,
}

/// The reference of tick k (model.md §16 step 4).
#[derive(Debug, Clone, Copy)]
struct RefNow {
    /// Reference time: τ_i − t_start, or the virtual time λ_i with formation feedback.
    time: f64,
    /// λ̇_i (1 without formation feedback).
    rate: f64,
    /// ξ_d and ξ̇_d at that time (the rate scaled by λ̇_i).
    sample: RefSample,
}

/// What the layers decide at tick k (model.md §16 steps 5–7): the values the messages
/// report and the integrators of step 8 take.
#[derive(Debug, Clone, Copy)]
struct Decision {
    /// The robot's own slot r_id, m.
    slot: Vec2,
    /// The reference point L2 tracks: p_i, or the slot itself without the group layer.
    target: Vec2,
    /// θ_r, v_r, ω_r.
    track: TrackRef,
    /// The kinematic demand u_k.
    uk: KinematicDemand,
    /// The dynamic controller's command, before the finiteness check.
    cmd: Command,
    /// The model σ̂ that command was computed with.
    sigma_hat: [f64; 4],
    /// ξ̇_i (the reference's own rate without the group layer).
    xi_dot: Xi,
    /// The tracking error e_i = r_i − r_id, m.
    e: Vec2,
    /// u_i, the reference point's velocity, m/s.
    u: Vec2,
}

impl Laws {
    /// L1 then L2 (model.md §6, §7, §9, §10): the estimator's rate from the neighbours'
    /// estimates, the governor's reference point, its heading, the command.
    fn group_layer(
        &self,
        run: &mut Running,
        state: &PlantState,
        r: &RefSample,
        heard: &Heard,
    ) -> Decision {
        let pos = Vec2::new(state.x, state.y);
        let limited = state.flags & LIMITED_LINEAR != 0;
        let xi_dot = self
            .estimator
            .rate(&run.xi, r, self.neighbour_estimates(&run.history, heard));
        let s = slot(&run.xi, &self.f);
        let s_rate = slot_rate(&run.xi, &xi_dot, &self.f);
        let e = pos - s;
        // a neighbour that is still driving back to its slot is not waited for
        let e_hat = heard
            .live
            .iter()
            .filter(|d| d.msg.flags & REJOINING == 0)
            .map(|d| Vec2::new(d.msg.e[0], d.msg.e[1]));
        let u = if run.governor.returning {
            self.governor.returning(&mut run.governor, &e, &s, &s_rate)
        } else {
            self.governor
                .velocity(&mut run.governor, &e, e_hat, &s, &s_rate, limited)
        };
        let track = run
            .heading
            .step(&u, s_rate.norm(), run.xi.theta, self.hold_speed, self.dt);
        let target = run.governor.p;
        let sigma_hat = run.dynamic.sigma_hat;
        let (uk, cmd) = self.track(run, &pos, state, &target, &track);
        Decision {
            slot: s,
            target,
            track,
            uk,
            cmd,
            sigma_hat,
            xi_dot,
            e,
            u,
        }
    }

    /// ξ̂_j of every live neighbour: its newest estimate, compared at the instant it
    /// was sent when delay compensation is on (model.md §6).
    fn neighbour_estimates<'a>(
        &'a self,
        history: &'a History,
        heard: &'a Heard,
    ) -> impl Iterator<Item = Xi> + 'a {
        heard.live.iter().map(move |d| {
            let xj = Xi::from_array(d.msg.xi);
            if self.compensation {
                let age = (heard.tau - d.msg.tau_s).clamp(0.0, self.link_timeout_s);
                history.compensate(&xj, age / self.dt)
            } else {
                xj
            }
        })
    }

    /// L2 alone on the robot's own clock-based slot, no neighbours (`tracking-only`), or
    /// the slot's velocities through the inverse model with no feedback at all
    /// (`feedforward`); model.md §7, §10.
    fn own_slot_layer(
        &self,
        run: &mut Running,
        state: &PlantState,
        r: &RefSample,
        feedforward: bool,
    ) -> Decision {
        let pos = Vec2::new(state.x, state.y);
        let (s, s_rate) = own_slot(r, &self.f);
        run.xi = r.xi;
        run.governor.p = s;
        let track = run
            .heading
            .step(&s_rate, s_rate.norm(), r.xi.theta, self.hold_speed, self.dt);
        let sigma_hat = run.dynamic.sigma_hat;
        let (uk, cmd) = if feedforward {
            let uk = KinematicDemand {
                v: track.v,
                w: track.omega,
            };
            (uk, run.dynamic.feedforward(uk, self.dt))
        } else {
            self.track(run, &pos, state, &s, &track)
        };
        Decision {
            slot: s,
            target: s,
            track,
            uk,
            cmd,
            sigma_hat,
            xi_dot: r.xi_dot,
            e: pos - s,
            u: s_rate,
        }
    }

    /// L2 on a reference point: kinematic gains (held while the slot stands), kinematic
    /// demand, dynamic command. σ̂ learns only from ticks whose velocities answer the
    /// controller's own command: while the base clamps it (the limit flags of this
    /// state), the velocity error is the clamp's, not the model's (model.md §10).
    fn track(
        &self,
        run: &mut Running,
        pos: &Vec2,
        state: &PlantState,
        target: &Vec2,
        track: &TrackRef,
    ) -> (KinematicDemand, Command) {
        if track.moving {
            run.gains = self.kinematic.gains(track);
        }
        let uk = self
            .kinematic
            .demand(pos, state.theta, target, track, &run.gains);
        let learn = state.flags & (LIMITED_LINEAR | LIMITED_ANGULAR) == 0;
        let cmd = run
            .dynamic
            .command(uk, state.v, state.omega, self.dt, learn);
        (uk, cmd)
    }
}

/// One robot: its parameters and its state between ticks.
#[derive(Debug, Clone)]
pub struct Robot {
    id: u32,
    mode: ControlMode,
    t_start: f64,
    laws: Laws,
    reference: Reference,
    /// The dynamic controller every run of the robot starts from (no history).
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
    /// Last tick's vectors, for this tick's.
    spare: Spare,
}

/// The vectors a tick fills, kept from the last (see [`Robot::recycle`]).
#[derive(Debug, Clone, Default)]
struct Spare {
    /// [`Heard::live`].
    live: Vec<Delivered>,
    /// [`TickOutput::peer`].
    peer: Option<PeerMessage>,
    /// [`TickOutput::telemetry`]'s link statistics.
    links: Vec<LinkStats>,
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

/// Robot `id`'s incoming links, with their link models, seeded from the scenario.
fn inbox_of(scenario: &Scenario, id: u32) -> Inbox {
    let links: Vec<(u32, LinkModel)> = scenario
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
        .collect();
    Inbox::new(
        id,
        &links,
        scenario.links.timeout_s,
        scenario.seed,
        scenario.formation_feedback(),
    )
}

impl Robot {
    /// Robot `id` of `scenario`.
    pub fn new(scenario: &Scenario, id: u32) -> Result<Self, RobotError> {
        let spec = scenario.robot(id).ok_or(RobotError::UnknownRobot(id))?;
        let g = &scenario.gains;
        let base = scenario.base_of(id);
        let links = &scenario.links;
        let sync = &scenario.sync;
        let f = scenario.slot(id);
        Ok(Self {
            id,
            mode: scenario.control,
            t_start: scenario.t_start_s,
            laws: Laws {
                dt: scenario.dt_s,
                f: Vec2::new(f[0], f[1]),
                compensation: links.compensation,
                hold_speed: g.hold_speed_mps,
                link_timeout_s: links.timeout_s,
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
            },
            reference: Reference::new(&scenario.trajectory),
            dynamic: match scenario.adaptation_of(id) {
                Some(a) => Dynamic::new(g.k_v, g.k_w, base.model()).adapting(a.gain, a.leak),
                None => Dynamic::new(g.k_v, g.k_w, base.model()),
            },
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
            inbox: inbox_of(scenario, id),
            feedback: scenario.formation_feedback().then(|| {
                let robots = scenario.robot_ids().last().copied().unwrap_or(0) as usize;
                FormationFeedback::new(g.kappa, g.gamma, links.timeout_s, robots)
            }),
            started: false,
            running: None,
            last_tick: None,
            poison_at: poison_tick(id),
            spare: Spare::default(),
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

    /// Hands over a neighbour's message (at any time before the tick it is due), read
    /// where it lies.
    pub fn accept(&mut self, msg: PeerView<'_>, now_tick: u64) -> Result<(), Rejection> {
        self.inbox.accept(msg, now_tick)
    }

    /// One tick k: model.md §16 steps 1–8.
    pub fn step(&mut self, state: &PlantState) -> TickOutput {
        self.notice_cut_off(state);
        // 1–2. clocks, messages, liveness, clock sync
        let heard = self.hear(state);
        // 3. start check
        self.started |= heard.tau >= self.t_start;
        // A restarted process (first tick > 0) with neighbours rejoins from their
        // estimates; until the first of them arrives it holds its base still.
        if self.must_rejoin(state.tick) {
            if heard.live.is_empty() {
                return self.waiting(state, &heard);
            }
            self.rejoin(state, heard.tau, &heard.live);
        }
        // 4. reference
        let r = self.reference_now(heard.tau, &heard.live);
        let mut run = match self.running.take() {
            Some(run) => run,
            None => self.first_run(state, &r.sample),
        };
        if self.poison_at == Some(state.tick) {
            run.xi = Xi::new(f64::NAN, f64::NAN, f64::NAN);
        }
        // 5–7, by control mode
        let decision = match self.mode {
            ControlMode::Full => self.laws.group_layer(&mut run, state, &r.sample, &heard),
            ControlMode::TrackingOnly => {
                self.laws.own_slot_layer(&mut run, state, &r.sample, false)
            }
            ControlMode::Feedforward => self.laws.own_slot_layer(&mut run, state, &r.sample, true),
        };
        // 7. messages of tick k
        let peer = self.peer_message(state.tick, &heard, &r, &run, &decision);
        let cmd = safe_command(state.tick, self.id, decision.cmd);
        let telemetry = self.telemetry(state.tick, &heard, &r, &run, &decision, &cmd);
        // 8. advance the integrators
        self.advance(&mut run, &decision, r.rate);
        self.running = Some(run);
        self.spare.live = heard.live;
        TickOutput {
            cmd,
            peer: Some(peer),
            telemetry,
        }
    }

    /// Cut off from the plant (across hosts: a link outage) long enough for its watchdog
    /// to brake the base: the robot's own state is stale and it stands behind its slot,
    /// so it rejoins the group as a restarted process does (model.md §14). The base is
    /// the same, so the model σ̂ it learned is kept (model.md §10).
    fn notice_cut_off(&mut self, state: &PlantState) {
        let k = state.tick;
        if self.last_tick.is_some_and(|l| k > l + 1) && state.flags & WATCHDOG != 0 {
            if let Some(run) = self.running.take() {
                self.dynamic.sigma_hat = run.dynamic.sigma_hat;
            }
        }
        self.last_tick = Some(k);
    }

    /// Steps 1–2 of model.md §16: the clocks, the messages due at k (stamped on
    /// delivery), link liveness, then the clock-sync step (it takes effect next tick).
    fn hear(&mut self, state: &PlantState) -> Heard {
        let clock = self.clock.read(state.t_s);
        let tau = self.sync.tau(clock);
        let (sync, feedback) = (&mut self.sync, &mut self.feedback);
        self.inbox.deliver(state.tick, clock, tau, |d, errors| {
            if let Some(echo) = &d.echo {
                sync.observe(d.msg.from, echo, d.msg.clock_s, d.arrival_clock_s);
            }
            if let Some(f) = feedback.as_mut() {
                f.merge(errors);
            }
        });
        // (into last tick's vector: a tick allocates nothing here)
        let mut heard = std::mem::take(&mut self.spare.live);
        heard.clear();
        heard.extend(self.inbox.live(clock).copied());
        let links_alive = heard
            .iter()
            .fold(0u64, |bits, d| bits | 1 << (d.msg.from - 1));
        let offsets = heard.iter().map(|d| (d.msg.from, d.msg.offset_s));
        self.sync.step(offsets, self.laws.dt);
        if self.mode != ControlMode::Full {
            heard.clear();
        }
        Heard {
            clock,
            tau,
            links_alive,
            live: heard,
        }
    }

    /// Whether this tick finds a group to rejoin: no memory yet although the run is
    /// under way (a restarted process, or one cut off), in `full` mode, with neighbours.
    fn must_rejoin(&self, k: u64) -> bool {
        self.running.is_none() && k > 0 && self.mode == ControlMode::Full && self.inbox.has_links()
    }

    /// ξ_d and ξ̇_d at τ_i − t_start, or at the virtual time λ_i with formation feedback
    /// (model.md §4, §7).
    fn reference_now(&self, tau: f64, live: &[Delivered]) -> RefNow {
        match &self.feedback {
            Some(f) => {
                let rate = f.rate(self.started, tau, live);
                let mut sample = self.reference.sample(f.lambda);
                sample.xi_dot = sample.xi_dot.scale(rate);
                sample.v *= rate;
                RefNow {
                    time: f.lambda,
                    rate,
                    sample,
                }
            }
            None => RefNow {
                time: tau - self.t_start,
                rate: 1.0,
                sample: self.reference.sample(tau - self.t_start),
            },
        }
    }

    /// The memory of a first tick (model.md §16, initial values): ξ_i on the reference,
    /// p_i on the slot, θ_r(−1) the robot's own heading, u_k(−1) = 0.
    fn first_run(&self, state: &PlantState, r: &RefSample) -> Running {
        let xi = r.xi;
        Running {
            xi,
            history: History::new(self.laws.link_timeout_s, self.laws.dt, xi),
            governor: GovernorState::at(slot(&xi, &self.laws.f)),
            heading: HeadingRef::new(state.theta),
            gains: KinematicGains::default(),
            dynamic: self.dynamic,
        }
    }

    /// Peer message k (model.md §16 step 7): stamps, ξ_i, ξ̇_i, e_i, λ_i, the error
    /// table, and the echo of every neighbour's newest message.
    fn peer_message(
        &mut self,
        k: u64,
        heard: &Heard,
        r: &RefNow,
        run: &Running,
        d: &Decision,
    ) -> PeerMessage {
        let header = PeerHeader {
            tick: k,
            from: self.id,
            flags: if self.started { STARTED } else { 0 }
                | if run.governor.returning { REJOINING } else { 0 },
            clock_s: heard.clock,
            tau_s: heard.tau,
            offset_s: self.sync.correction_s(),
            xi: run.xi.to_array(),
            xi_dot: d.xi_dot.to_array(),
            e: [d.e.x, d.e.y],
            lambda_s: r.time,
            lambda_dot: r.rate,
            echoes: 0,
            errors: 0,
        };
        let echoes = self.inbox.newest_all().map(|(j, n)| {
            let echo = Echo {
                sent_clock_s: n.msg.clock_s,
                received_clock_s: n.arrival_clock_s,
            };
            PeerEntry::echo(j, echo)
        });
        let mut peer = self
            .spare
            .peer
            .take()
            .unwrap_or_else(|| PeerMessage::empty(self.id));
        match self.feedback.as_mut() {
            Some(f) => {
                f.refresh_own(self.id, heard.tau, d.e.norm());
                peer.refill(header, echoes, f.entries());
            }
            None => peer.refill(header, echoes, []),
        }
        peer
    }

    /// Telemetry k, for the supervisor's metrics.
    fn telemetry(
        &mut self,
        k: u64,
        heard: &Heard,
        r: &RefNow,
        run: &Running,
        d: &Decision,
        cmd: &VelocityCommand,
    ) -> RobotTelemetry {
        let head = TelemetryHeader {
            links_alive: heard.links_alive,
            tick: k,
            robot: self.id,
            flags: if self.started { TELEMETRY_STARTED } else { 0 }
                | if cmd.flags & COMMAND_INVALID != 0 {
                    TELEMETRY_INVALID_COMMAND
                } else {
                    0
                },
            clock_s: heard.clock,
            tau_s: heard.tau,
            lambda_s: r.time,
            x_ref: d.target.x,
            y_ref: d.target.y,
            theta_ref: d.track.theta,
            u_kv: d.uk.v,
            u_kw: d.uk.w,
            u_v: cmd.u_v,
            u_w: cmd.u_w,
            xi: run.xi.to_array(),
            slot: [d.slot.x, d.slot.y],
            sigma_hat: d.sigma_hat,
            rejected_messages: self.inbox.rejected(),
            ..TelemetryHeader::default()
        };
        let mut links = std::mem::take(&mut self.spare.links);
        self.inbox.stats_into(&mut links);
        RobotTelemetry::new(head, links)
    }

    /// Takes back a tick's output once it is sent, so that the next tick fills the same
    /// vectors in the room they have (with [`Heard::live`], a robot's tick makes no
    /// vector of its own once the first is done; an inbox with formation feedback still
    /// copies each message's error entries).
    pub fn recycle(&mut self, out: TickOutput) {
        if out.peer.is_some() {
            self.spare.peer = out.peer;
        }
        self.spare.links = out.telemetry.links;
    }

    /// Step 8 of model.md §16: p_i, ξ_i (and its history), λ_i.
    fn advance(&mut self, run: &mut Running, d: &Decision, lambda_dot: f64) {
        let dt = self.laws.dt;
        if self.mode == ControlMode::Full {
            run.governor.p += d.u * dt;
            run.xi = run.xi.add_wrapped(&d.xi_dot.scale(dt));
            run.history.push(run.xi);
        }
        if let Some(f) = self.feedback.as_mut() {
            f.lambda += dt * lambda_dot;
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
            history: History::new(timeout, self.laws.dt, xi),
            governor: GovernorState::returning_from(Vec2::new(state.x, state.y)),
            heading: HeadingRef::new(state.theta),
            gains: KinematicGains::default(),
            dynamic,
        });
    }

    /// The output of a tick spent waiting to rejoin: a zero command, no peer message.
    fn waiting(&self, state: &PlantState, heard: &Heard) -> TickOutput {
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
            telemetry: RobotTelemetry::new(
                TelemetryHeader {
                    tick: state.tick,
                    robot: self.id,
                    flags: if self.started { TELEMETRY_STARTED } else { 0 },
                    clock_s: heard.clock,
                    tau_s: heard.tau,
                    lambda_s: heard.tau - self.t_start,
                    x_ref: state.x,
                    y_ref: state.y,
                    theta_ref: state.theta,
                    u_kv: 0.0,
                    u_kw: 0.0,
                    u_v: 0.0,
                    u_w: 0.0,
                    xi: [state.x, state.y, state.theta],
                    slot: [state.x, state.y],
                    sigma_hat: self.dynamic.sigma_hat,
                    rejected_messages: self.inbox.rejected(),
                    links_alive: heard.links_alive,
                    ..TelemetryHeader::default()
                },
                self.inbox.stats(),
            ),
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

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    /// Two robots abreast on a straight line at 0.1 m/s, one tick links.
    fn scenario(control: &str) -> Scenario {
        let text = format!(
            r#"
name = "t"
control = "{control}"
[trajectory]
kind = "line"
start_m = [0.0, 0.0]
heading_deg = 0.0
speed_mps = 0.1
length_m = 5.0
[[robots]]
id = 1
slot_m = [0.0, 0.0]
[[robots]]
id = 2
slot_m = [0.0, 0.5]
"#
        );
        Scenario::from_toml(&text, "t").unwrap()
    }

    /// The plant's state of robot `id` at tick `tick` (dt = 0.01 s), at rest.
    fn state(id: u32, tick: u64, x: f64, y: f64) -> PlantState {
        PlantState {
            tick,
            t_s: tick as f64 * 0.01,
            robot: id,
            flags: 0,
            x,
            y,
            theta: 0.0,
            v: 0.0,
            omega: 0.0,
        }
    }

    /// Robot 1 alone (nobody's messages reach it) from tick 0 to `last`, on its slot:
    /// its peer message of the last tick.
    fn lone_robot_1(s: &Scenario, last: u64) -> PeerMessage {
        let mut r1 = Robot::new(s, 1).unwrap();
        let mut peer = None;
        for k in 0..=last {
            peer = r1.step(&state(1, k, 0.1 * k as f64 * 0.01, 0.0)).peer;
        }
        peer.unwrap()
    }

    #[test]
    fn a_recycled_output_is_refilled_in_place_and_changes_nothing() {
        let s = scenario("full");
        let (mut kept, mut fresh) = (Robot::new(&s, 1).unwrap(), Robot::new(&s, 1).unwrap());
        // robot 2's message of each tick reaches robot 1 (a link, an echo to send back)
        let mut r2 = Robot::new(&s, 2).unwrap();
        for k in 0..50 {
            let st = state(1, k, 0.001 * k as f64, 0.0);
            let (mut a, b) = (kept.step(&st), fresh.step(&st));
            assert_eq!(format!("{a:?}"), format!("{b:?}"), "tick {k}");
            if k > 0 {
                // the room given back last tick is this tick's (a new vector's would be
                // its length)
                let peer = a.peer.as_ref().unwrap();
                assert!(peer.entries.capacity() >= 100, "tick {k}");
                assert!(a.telemetry.links.capacity() >= 100, "tick {k}");
            }
            a.peer.as_mut().unwrap().entries.reserve(100);
            a.telemetry.links.reserve(100);
            kept.recycle(a);
            if let Some(m) = r2.step(&state(2, k, 0.0, 0.5)).peer {
                kept.accept(m.view(), k + 1).unwrap();
                fresh.accept(m.view(), k + 1).unwrap();
            }
        }
    }

    #[test]
    fn a_robot_that_starts_with_the_run_never_waits_for_its_neighbours() {
        let s = scenario("full");
        let mut r = Robot::new(&s, 2).unwrap();
        let out = r.step(&state(2, 0, 0.0, 0.5));
        assert!(out.peer.is_some(), "tick 0 has a peer message");
        assert_eq!(
            out.telemetry.head.flags & TELEMETRY_STARTED,
            TELEMETRY_STARTED
        );
        // on its slot, at rest, before the reference moves: the slot is where it stands
        assert_eq!(out.telemetry.head.slot, [0.0, 0.5]);
    }

    #[test]
    fn a_restarted_robot_waits_still_and_silent_until_it_hears_a_neighbour() {
        let s = scenario("full");
        let mut r = Robot::new(&s, 2).unwrap();
        for k in 100..110 {
            let st = state(2, k, 0.3, 0.4);
            let out = r.step(&st);
            assert!(
                out.peer.is_none(),
                "tick {k}: no peer message while waiting"
            );
            assert_eq!((out.cmd.u_v, out.cmd.u_w, out.cmd.flags), (0.0, 0.0, 0));
            assert_eq!(out.cmd.tick, k);
            let t = out.telemetry;
            assert_eq!(
                (t.head.x_ref, t.head.y_ref),
                (0.3, 0.4),
                "the reference is where it stands"
            );
            assert_eq!(t.head.xi, [0.3, 0.4, 0.0]);
            assert_eq!(t.head.links_alive, 0);
        }
    }

    #[test]
    fn a_restarted_robot_rejoins_from_its_neighbours_estimate_brought_to_now() {
        let s = scenario("full");
        let from_1 = lone_robot_1(&s, 99);
        let mut r = Robot::new(&s, 2).unwrap();
        // it has waited one tick already
        assert!(r.step(&state(2, 99, 0.3, 0.4)).peer.is_none());
        r.accept(from_1.view(), 100).unwrap();
        let out = r.step(&state(2, 100, 0.3, 0.4));
        let peer = out.peer.expect("a peer message once it rejoined");
        let from_1 = from_1.header;
        assert_eq!(
            peer.header.flags & REJOINING,
            REJOINING,
            "it says it is on its way back"
        );
        assert_eq!(out.telemetry.head.links_alive, 0b1);
        // ξ_2 = ξ_1 + Δt ξ̇_1, Δt = τ_2 − τ_1(send) = one tick
        let age = out.telemetry.head.tau_s - from_1.tau_s;
        assert_relative_eq!(age, 0.01, epsilon = 1e-12);
        for c in 0..3 {
            assert_relative_eq!(
                out.telemetry.head.xi[c],
                from_1.xi[c] + age * from_1.xi_dot[c],
                epsilon = 1e-12
            );
        }
        // its reference point starts where it stands, not on its slot
        assert_eq!(
            (out.telemetry.head.x_ref, out.telemetry.head.y_ref),
            (0.3, 0.4)
        );
        assert!(out.cmd.u_v.is_finite() && out.cmd.u_w.is_finite());
    }

    #[test]
    fn a_restarted_robot_without_the_group_layer_does_not_wait() {
        for control in ["tracking-only", "feedforward"] {
            let s = scenario(control);
            let mut r = Robot::new(&s, 2).unwrap();
            let out = r.step(&state(2, 100, 0.1, 0.5));
            assert!(out.peer.is_some(), "{control}");
            // L2 tracks the robot's own clock-based slot at t = 1 s: (0.1, 0.5)
            assert_relative_eq!(out.telemetry.head.x_ref, 0.1, epsilon = 1e-9);
            assert_relative_eq!(out.telemetry.head.y_ref, 0.5, epsilon = 1e-9);
            assert_eq!(
                (out.telemetry.head.x_ref, out.telemetry.head.y_ref),
                (out.telemetry.head.slot[0], out.telemetry.head.slot[1]),
                "{control}: the target is the slot itself"
            );
        }
    }

    #[test]
    fn a_robot_cut_off_until_the_watchdog_braked_it_waits_and_rejoins() {
        let s = scenario("full");
        let mut r1 = Robot::new(&s, 1).unwrap();
        let mut r2 = Robot::new(&s, 2).unwrap();
        let mut to_2: Option<PeerMessage> = None;
        for k in 0..20 {
            if let Some(m) = to_2.take() {
                r2.accept(m.view(), k).unwrap();
            }
            to_2 = r1.step(&state(1, k, 0.0, 0.0)).peer;
            assert!(r2.step(&state(2, k, 0.0, 0.5)).peer.is_some());
        }
        // ticks 20..=99 never reached robot 2; its base was braked meanwhile
        let mut braked = state(2, 100, 0.05, 0.5);
        braked.flags = WATCHDOG;
        let out = r2.step(&braked);
        assert!(
            out.peer.is_none(),
            "robot 1's last message is 0.8 s old: dead link"
        );
        assert_eq!((out.cmd.u_v, out.cmd.u_w), (0.0, 0.0));
        let from_1 = lone_robot_1(&s, 100);
        r2.accept(from_1.view(), 101).unwrap();
        let out = r2.step(&state(2, 101, 0.05, 0.5));
        let peer = out.peer.expect("rejoined");
        assert_eq!(peer.header.flags & REJOINING, REJOINING);
        assert_eq!(
            (out.telemetry.head.x_ref, out.telemetry.head.y_ref),
            (0.05, 0.5)
        );
    }

    #[test]
    fn a_robot_cut_off_keeps_the_model_it_learned() {
        let mut s = scenario("full");
        s.gains.adaptation = true;
        let nominal = s.base.model();
        let mut r = Robot::new(&s, 2).unwrap();
        // its base answers a fifth of the speed asked: σ̂3 must grow
        let mut learned = nominal;
        for k in 0..50 {
            let mut st = state(2, k, 0.0002 * k as f64, 0.5);
            st.v = 0.02;
            learned = r.step(&st).telemetry.head.sigma_hat;
        }
        assert!(learned[2] > nominal[2], "{learned:?}");
        assert_eq!(learned[0], nominal[0], "Γ1 = 0 by default");
        let mut braked = state(2, 200, 0.01, 0.5);
        braked.flags = WATCHDOG;
        let out = r.step(&braked);
        assert!(out.peer.is_none(), "it waits to rejoin");
        let kept = out.telemetry.head.sigma_hat;
        assert!(kept[2] >= learned[2], "{kept:?} against {learned:?}");
        // the braked tick may learn once more, but nothing is reset
        assert_relative_eq!(kept[2], learned[2], max_relative = 0.05);
        // a fresh process starts from the nominal model
        let fresh = Robot::new(&s, 2).unwrap().step(&state(2, 200, 0.01, 0.5));
        assert_eq!(fresh.telemetry.head.sigma_hat, nominal);
    }

    #[test]
    fn a_late_tick_without_the_watchdog_is_no_cut_off() {
        let s = scenario("full");
        let mut r = Robot::new(&s, 2).unwrap();
        r.step(&state(2, 0, 0.0, 0.5));
        // a skipped tick alone (real time: a late state) keeps the robot's memory
        let out = r.step(&state(2, 5, 0.0, 0.5));
        assert!(out.peer.is_some());
        assert_eq!(out.peer.unwrap().header.flags & REJOINING, 0);
    }

    #[test]
    fn the_group_layer_reports_its_error_against_its_own_estimate_of_the_slot() {
        let s = scenario("full");
        let mut r = Robot::new(&s, 2).unwrap();
        let out = r.step(&state(2, 0, 0.02, 0.47));
        let peer = out.peer.unwrap();
        // ξ_2(0) is the reference's start pose, so the slot is (0, 0.5)
        assert_eq!(out.telemetry.head.slot, [0.0, 0.5]);
        assert_relative_eq!(peer.header.e[0], 0.02, epsilon = 1e-15);
        assert_relative_eq!(peer.header.e[1], -0.03, epsilon = 1e-15);
        // p_2(0) is the slot, and L2 tracks it
        assert_eq!(
            (out.telemetry.head.x_ref, out.telemetry.head.y_ref),
            (0.0, 0.5)
        );
    }

    #[test]
    fn feedforward_commands_ignore_the_measured_velocities() {
        let s = scenario("feedforward");
        let mut a = Robot::new(&s, 1).unwrap();
        let mut b = Robot::new(&s, 1).unwrap();
        for k in 0..5 {
            let calm = state(1, k, 0.0, 0.0);
            let mut shaken = calm;
            (shaken.v, shaken.omega) = (0.3, -0.2);
            assert_eq!(a.step(&calm).cmd, b.step(&shaken).cmd, "tick {k}");
        }
        let s = scenario("tracking-only");
        let mut a = Robot::new(&s, 1).unwrap();
        let mut b = Robot::new(&s, 1).unwrap();
        let calm = state(1, 3, 0.0, 0.0);
        let mut shaken = calm;
        shaken.v = 0.3;
        assert_ne!(
            a.step(&calm).cmd,
            b.step(&shaken).cmd,
            "tracking-only feeds back v"
        );
    }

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
