//! What makes a scenario usable: every value in range, a connected graph, kills and
//! restarts that alternate, and the stability bounds of the discrete loops at the
//! scenario's tick (docs/scenarios.md gives each bound's reason).

use super::*;
use crate::MAX_ROBOTS;
use std::collections::BTreeSet;

impl Scenario {
    /// Every problem with the scenario's values, one line each (empty: it is usable).
    pub fn validate(&self) -> Vec<String> {
        let mut p = Vec::new();
        let mut check = |ok: bool, msg: String| {
            if !ok {
                p.push(msg);
            }
        };
        self.validate_timing(&mut check);
        validate_names(self, &mut check);
        validate_trajectory(&self.trajectory, &mut check);
        validate_gains(&self.gains, &mut check);
        validate_adaptation(self, &mut check);
        validate_base("base", &self.base, &mut check);
        self.validate_links(&mut check);
        let ids = self.validate_robots(&mut check);
        self.validate_formation(&mut check);
        self.validate_link_overrides(&ids, &mut check);
        self.validate_graph(&ids, &mut check);
        self.validate_events(&ids, &mut check);
        self.validate_lifecycle(&mut check);
        if self.dt_s.is_finite() && (1e-4..=0.1).contains(&self.dt_s) {
            self.validate_loops(&mut check);
        }
        if let Some(placement) = &self.placement {
            self.validate_placement(placement, &ids, &mut check);
        }
        p
    }

    /// The tick, the start and the length of the run.
    fn validate_timing(&self, check: &mut impl FnMut(bool, String)) {
        let duration = self.duration_s();
        check(
            self.dt_s.is_finite() && (1e-4..=0.1).contains(&self.dt_s),
            format!("dt_s = {}: must be within 0.0001..=0.1 s", self.dt_s),
        );
        check(
            self.t_start_s.is_finite() && (0.0..=3600.0).contains(&self.t_start_s),
            format!("t_start_s = {}: must be within 0..=3600 s", self.t_start_s),
        );
        check(
            duration.is_finite() && duration > 0.0 && duration <= 86_400.0,
            format!("duration_s = {duration}: must be within (0, 86400] s"),
        );
        if self.dt_s.is_finite() && self.dt_s > 0.0 && duration.is_finite() && duration > 0.0 {
            check(
                self.ticks() >= 1,
                format!(
                    "duration_s = {duration} with dt_s = {}: rounds to 0 ticks; a run needs at least one tick (duration ≥ dt/2)",
                    self.dt_s
                ),
            );
            check(
                duration / self.dt_s <= 1e8,
                format!(
                    "duration_s / dt_s = {}: at most 1e8 ticks",
                    duration / self.dt_s
                ),
            );
        }
    }

    /// The link model and the clock synchronization's gain.
    fn validate_links(&self, check: &mut impl FnMut(bool, String)) {
        let l = &self.links;
        check(
            l.delay_ticks >= 1,
            format!("links.delay_ticks = {}: must be ≥ 1", l.delay_ticks),
        );
        check(
            l.jitter_ticks < l.delay_ticks.max(1),
            format!(
                "links.jitter_ticks = {}: must be below delay_ticks = {} (every delay ≥ 1 tick)",
                l.jitter_ticks, l.delay_ticks
            ),
        );
        check(
            l.delay_ticks.saturating_add(l.jitter_ticks) <= 1000,
            format!(
                "links.delay_ticks + links.jitter_ticks = {}: at most 1000",
                l.delay_ticks.saturating_add(l.jitter_ticks)
            ),
        );
        check(
            l.loss.is_finite() && (0.0..1.0).contains(&l.loss),
            format!("links.loss = {}: must be within [0, 1)", l.loss),
        );
        check(
            l.timeout_s.is_finite() && l.timeout_s > 0.0 && l.timeout_s <= 60.0,
            format!(
                "links.timeout_s = {}: must be within (0, 60] s",
                l.timeout_s
            ),
        );
        check(
            self.sync.kappa_s.is_finite() && self.sync.kappa_s >= 0.0,
            format!("sync.kappa_s = {}: must be ≥ 0", self.sync.kappa_s),
        );
    }

    /// The robots: count, unique ids, slots, initial states, bases, clocks; returns the ids.
    fn validate_robots(&self, check: &mut impl FnMut(bool, String)) -> BTreeSet<u32> {
        let n = self.robots.len();
        check(
            (1..=MAX_ROBOTS).contains(&n),
            format!("robots: {n} given, a group has 1..={MAX_ROBOTS}"),
        );
        let mut ids = BTreeSet::new();
        for r in &self.robots {
            check(
                (1..=MAX_ROBOTS as u32).contains(&r.id),
                format!("robots.id = {}: must be within 1..={MAX_ROBOTS}", r.id),
            );
            check(
                ids.insert(r.id),
                format!("robots.id = {}: appears twice, ids must be unique", r.id),
            );
            match r.slot_m {
                None => check(
                    false,
                    format!(
                        "robot {}: no slot_m and no [formation] to generate one",
                        r.id
                    ),
                ),
                Some(slot) => check(
                    slot.iter().all(|v| v.is_finite() && v.abs() <= 1e4),
                    format!(
                        "robot {}: slot_m = {slot:?}: must be finite, within ±1e4 m",
                        r.id
                    ),
                ),
            }
            if let Some(i) = &r.initial {
                check(
                    [i.x_m, i.y_m, i.theta_deg, i.v_mps, i.w_radps]
                        .iter()
                        .all(|v| v.is_finite() && v.abs() <= 1e6),
                    format!("robot {}: initial state must be finite", r.id),
                );
            }
            if let Some(b) = &r.base {
                validate_base(&format!("robot {}: base", r.id), b, check);
            }
            check(
                r.clock_offset_s.is_finite() && r.clock_offset_s.abs() <= 3600.0,
                format!(
                    "robot {}: clock_offset_s = {}: must be within ±3600 s",
                    r.id, r.clock_offset_s
                ),
            );
            check(
                r.clock_drift_ppm.is_finite() && r.clock_drift_ppm.abs() <= 1e4,
                format!(
                    "robot {}: clock_drift_ppm = {}: must be within ±10000",
                    r.id, r.clock_drift_ppm
                ),
            );
        }
        for (a, ra) in self.robots.iter().enumerate() {
            for rb in &self.robots[a + 1..] {
                let (Some(sa), Some(sb)) = (ra.slot_m, rb.slot_m) else {
                    continue;
                };
                check(
                    (sa[0] - sb[0]).hypot(sa[1] - sb[1]) > 1e-3,
                    format!(
                        "robots {} and {}: slots {sa:?} and {sb:?} coincide; slots must be distinct",
                        ra.id, rb.id
                    ),
                );
            }
        }
        ids
    }

    /// A generated formation's count and size.
    fn validate_formation(&self, check: &mut impl FnMut(bool, String)) {
        if let Some(f) = &self.formation {
            if let Some(count) = f.count {
                check(
                    count <= MAX_ROBOTS as u32,
                    format!("formation.count = {count}: a group has 1..={MAX_ROBOTS} robots"),
                );
            }
            check(
                f.spacing_m.is_finite() && f.spacing_m >= 0.01 && f.spacing_m <= 1e3,
                format!(
                    "formation.spacing_m = {}: must be within 0.01..=1000 m",
                    f.spacing_m
                ),
            );
            check(
                f.radius_m.is_finite() && f.radius_m >= 0.01 && f.radius_m <= 1e3,
                format!(
                    "formation.radius_m = {}: must be within 0.01..=1000 m",
                    f.radius_m
                ),
            );
        }
    }

    /// Per-link overrides join robots of the group and stay in range.
    fn validate_link_overrides(&self, ids: &BTreeSet<u32>, check: &mut impl FnMut(bool, String)) {
        for o in &self.link_overrides {
            check(
                ids.contains(&o.from) && ids.contains(&o.to) && o.from != o.to,
                format!(
                    "link {} → {}: must join two different robots of the group",
                    o.from, o.to
                ),
            );
            let m = self.link_model(o.from, o.to);
            check(
                m.delay_ticks >= 1 && m.jitter_ticks < m.delay_ticks && m.delay_ticks <= 1000,
                format!(
                    "link {} → {}: delay_ticks = {}, jitter_ticks = {}: need 1 ≤ delay ≤ 1000 and jitter < delay",
                    o.from, o.to, m.delay_ticks, m.jitter_ticks
                ),
            );
            check(
                m.loss.is_finite() && (0.0..1.0).contains(&m.loss),
                format!(
                    "link {} → {}: loss = {}: must be within [0, 1)",
                    o.from, o.to, m.loss
                ),
            );
        }
    }

    /// The communication graph: explicit edges, connected for the group layer, a clock reference that exists.
    fn validate_graph(&self, ids: &BTreeSet<u32>, check: &mut impl FnMut(bool, String)) {
        if self.topology == Topology::Edges {
            check(
                !self.edges.is_empty(),
                "topology = \"edges\" needs a non-empty `edges` list of [i, j] pairs".to_owned(),
            );
        }
        for &[a, b] in &self.edges {
            check(
                ids.contains(&a) && ids.contains(&b) && a != b,
                format!("edges: [{a}, {b}] must join two different robots of the group"),
            );
        }
        if self.control == ControlMode::Full && ids.len() > 1 && !self.connected() {
            check(
                false,
                format!(
                    "topology = {:?}: the graph is not connected, so the group layer cannot agree; add links",
                    self.topology
                ),
            );
        }
        if let Some(reference) = self.sync.clock_reference {
            check(
                ids.contains(&reference),
                format!("sync.clock_reference = {reference}: no robot has that id"),
            );
        }
    }

    /// Events inside the run, on robots that exist, with values in range.
    fn validate_events(&self, ids: &BTreeSet<u32>, check: &mut impl FnMut(bool, String)) {
        let duration = self.duration_s();
        for e in &self.events {
            let t = e.t_s();
            check(
                t.is_finite() && t >= 0.0 && t < duration,
                format!("event at t_s = {t}: must be within the run, [0, {duration}) s"),
            );
            check(
                ids.contains(&e.robot()),
                format!("event at t_s = {t}: robot {} does not exist", e.robot()),
            );
            match e {
                Event::Efficiency { value, .. } => check(
                    value.is_finite() && *value > 0.0 && *value <= 1.0,
                    format!(
                        "efficiency event at t_s = {t}: value = {value}: must be within (0, 1]"
                    ),
                ),
                Event::VMax { value, .. } => check(
                    value.is_finite() && *value > 0.0 && *value <= 100.0,
                    format!(
                        "v-max event at t_s = {t}: value = {value}: must be within (0, 100] m/s"
                    ),
                ),
                Event::Kill { .. } | Event::Restart { .. } => {}
            }
        }
    }

    /// A run across hosts: the placement itself, and no scheduled kills or restarts.
    fn validate_placement(
        &self,
        placement: &crate::placement::Placement,
        ids: &BTreeSet<u32>,
        check: &mut impl FnMut(bool, String),
    ) {
        placement.validate(ids, check);
        for e in &self.events {
            check(
                !matches!(e, Event::Kill { .. } | Event::Restart { .. }),
                format!(
                    "{} event at t_s = {}: scheduled kills and restarts need every robot on one host (no [placement]); to cut a host off, cut its link",
                    if matches!(e, Event::Kill { .. }) { "kill" } else { "restart" },
                    e.t_s()
                ),
            );
        }
    }

    /// The bounds where the discrete controllers and the plant's integration stay stable
    /// at this tick (docs/scenarios.md, "Stability bounds", gives each one's reason).
    /// Every update of the runtime is one explicit step of dt, so a gain is only
    /// meaningful while gain × dt stays small: past it a value that should decay grows,
    /// tick by tick, until it is no longer finite.
    fn validate_loops(&self, check: &mut impl FnMut(bool, String)) {
        let dt = self.dt_s;
        let g = &self.gains;
        let d_max = self.max_neighbours() as f64;
        within_one_tick(
            check,
            g.gamma * dt,
            format!("gains.gamma × dt_s = {} × {dt}", g.gamma),
            "the estimator's pull must not overshoot the value it pulls towards",
            1.0 / dt,
            "gains.gamma",
        );
        if d_max > 0.0 || g.alpha > 0.0 {
            let rate = g.alpha + g.k_ij * d_max;
            within_one_tick(
                check,
                rate * dt,
                format!(
                    "(gains.alpha + gains.k_ij × {d_max} neighbours) × dt_s = ({} + {} × {d_max}) × {dt}",
                    g.alpha, g.k_ij
                ),
                "the governor's restoring and coupling pull must not overshoot",
                (1.0 / dt - g.alpha) / d_max.max(1.0),
                "gains.k_ij",
            );
        }
        if self.sync.enabled && d_max > 0.0 {
            within_one_tick(
                check,
                self.sync.kappa_s * dt * d_max,
                format!(
                    "sync.kappa_s × dt_s × {d_max} neighbours = {} × {dt} × {d_max}",
                    self.sync.kappa_s
                ),
                "each clock-consensus step must stay a weighted mean of the (delayed) clocks, or the corrections grow without bound",
                1.0 / (dt * d_max),
                "sync.kappa_s",
            );
        }
        validate_base_loops("base", &self.base, g, dt, check);
        for r in &self.robots {
            if let Some(b) = &r.base {
                validate_base_loops(&format!("robot {}: base", r.id), b, g, dt, check);
            }
        }
        let longest = self
            .robot_ids()
            .iter()
            .flat_map(|&to| self.neighbours(to).into_iter().map(move |from| (from, to)))
            .map(|(from, to)| {
                let l = self.link_model(from, to);
                l.delay_ticks.saturating_add(l.jitter_ticks)
            })
            .max()
            .unwrap_or(
                self.links
                    .delay_ticks
                    .saturating_add(self.links.jitter_ticks),
            );
        let oldest_s = f64::from(longest) * dt;
        check(
            !self.links.timeout_s.is_finite() || self.links.timeout_s > oldest_s,
            format!(
                "links.timeout_s = {}: must exceed the longest link delay, {longest} ticks = {oldest_s} s (delay compensation reaches back only timeout_s, and every message arrives that old)",
                self.links.timeout_s
            ),
        );
    }

    /// Kills and restarts must alternate per robot, in time order, a tick apart at least.
    fn validate_lifecycle(&self, check: &mut impl FnMut(bool, String)) {
        let mut lifecycle: Vec<(f64, bool, u32)> = self
            .events
            .iter()
            .filter_map(|e| match e {
                Event::Kill { t_s, robot } => Some((*t_s, true, *robot)),
                Event::Restart { t_s, robot } => Some((*t_s, false, *robot)),
                _ => None,
            })
            .collect();
        lifecycle.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut killed_at = std::collections::BTreeMap::new();
        for (t, kill, robot) in lifecycle {
            if kill {
                check(
                    killed_at.insert(robot, t).is_none(),
                    format!("kill at t_s = {t}: robot {robot} is already dead (restart it first)"),
                );
            } else {
                match killed_at.remove(&robot) {
                    None => check(
                        false,
                        format!("restart at t_s = {t}: robot {robot} is not dead (kill it first)"),
                    ),
                    Some(k) => check(
                        self.tick_of(t) > self.tick_of(k),
                        format!(
                            "restart at t_s = {t}: must come at least a tick after robot {robot}'s kill at {k} s"
                        ),
                    ),
                }
            }
        }
    }
}

/// Checks that `product` (a rate × dt) is at most 1, the bound of an explicit step that
/// never overshoots; `what` spells the product, `why` the reason, and the message says
/// the largest value `field` may take at this tick.
fn within_one_tick(
    check: &mut impl FnMut(bool, String),
    product: f64,
    what: String,
    why: &str,
    largest: f64,
    field: &str,
) {
    // a non-finite input is reported by its own range check
    check(
        !product.is_finite() || product <= 1.0,
        format!("{what} = {product}: must be ≤ 1 ({why}); at this dt, {field} ≤ {largest:.4}"),
    );
}

/// σ1, σ2 (time constants, s) and σ3, σ4 (dimensionless) of a meaningful base.
const SIGMA_TIME_S: std::ops::RangeInclusive<f64> = 1e-3..=100.0;
const SIGMA_GAIN: std::ops::RangeInclusive<f64> = 0.1..=10.0;

/// RK4's stability interval on the negative real axis is [−2.785, 0]: the plant's own
/// decay rates σ3/σ1 and σ4/σ2 times dt must stay inside it, with a margin.
pub const RK4_RATE_DT_MAX: f64 = 2.5;

/// The per-base bounds at tick `dt`: the plant's integration, the dynamic controller's
/// velocity loops and the kinematic controller's gains at full speed.
fn validate_base_loops(
    what: &str,
    b: &Base,
    g: &Gains,
    dt: f64,
    check: &mut impl FnMut(bool, String),
) {
    let [s1, s2, s3, s4] = b.sigma;
    let [h1, h2, h3, h4] = b.model();
    for (name, rate) in [("σ3/σ1", s3 / s1), ("σ4/σ2", s4 / s2)] {
        check(
            !rate.is_finite() || rate * dt <= RK4_RATE_DT_MAX,
            format!(
                "{what}.sigma: {name} × dt_s = {} × {dt} = {}: must be ≤ {RK4_RATE_DT_MAX} (the plant's RK4 step is unstable for a base faster than the tick; lower dt_s or raise σ1, σ2)",
                rate, rate * dt
            ),
        );
    }
    // closed-loop decay rate of the velocity error: (σ̂1 k_v + σ3 − σ̂3) / σ1
    for (name, gain, own, model, time, model_time) in [
        ("linear", g.k_v, s3, h3, s1, h1),
        ("angular", g.k_w, s4, h4, s2, h2),
    ] {
        let rate = (model_time * gain + own - model) / time;
        check(
            !rate.is_finite() || (rate > 0.0 && rate * dt <= 1.0),
            format!(
                "{what}: the {name} velocity loop decays at (σ̂·k + σ − σ̂)/σ = {rate} s⁻¹; rate × dt_s = {} must be within (0, 1] (lower k_{}, or bring sigma_hat closer to sigma)",
                rate * dt,
                if name == "linear" { "v" } else { "w" }
            ),
        );
    }
    let k1 = 2.0 * g.zeta * g.g.sqrt() * b.v_max_mps;
    check(
        !k1.is_finite() || k1 * dt <= 1.0,
        format!(
            "{what}: the kinematic gain at full speed, 2·zeta·√g·v_max_mps = {k1} s⁻¹; × dt_s = {} must be ≤ 1 (the tracking correction of one tick must not overshoot; lower g or v_max_mps)",
            k1 * dt
        ),
    );
    check(
        !b.w_max_radps.is_finite() || b.w_max_radps * dt <= 1.0,
        format!(
            "{what}.w_max_radps × dt_s = {}: must be ≤ 1 rad (a heading that turns further in one tick cannot be followed, its rate wraps)",
            b.w_max_radps * dt
        ),
    );
}

/// Names reach terminals, CSV headers and SVG (XML) files: control characters (ESC,
/// BEL, NUL, …) would garble the first and make the last invalid, so none are allowed.
fn validate_names(s: &Scenario, check: &mut impl FnMut(bool, String)) {
    for (field, text) in [("name", &s.name), ("description", &s.description)] {
        check(
            !text.chars().any(char::is_control),
            format!("{field} = {text:?}: must not contain control characters"),
        );
    }
}

/// The trajectory's own values, one match arm per kind (line, circle, lemniscate,
/// waypoints): long because each kind has its own fields, and one arm per kind keeps a
/// kind's checks next to each other.
fn validate_trajectory(t: &Trajectory, check: &mut impl FnMut(bool, String)) {
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite() && x.abs() <= 1e6);
    match t {
        Trajectory::Line {
            start_m,
            heading_deg,
            speed_mps,
            length_m,
        } => {
            check(
                finite(start_m) && heading_deg.is_finite(),
                "trajectory: start_m and heading_deg must be finite".to_owned(),
            );
            check(
                speed_mps.is_finite() && speed_mps.abs() >= 1e-3 && speed_mps.abs() <= 10.0,
                format!(
                    "trajectory.speed_mps = {speed_mps}: |speed| must be within 0.001..=10 m/s"
                ),
            );
            check(
                length_m.is_finite() && *length_m > 0.0 && *length_m <= 1e6,
                format!("trajectory.length_m = {length_m}: must be within (0, 1e6] m"),
            );
        }
        Trajectory::Circle {
            centre_m,
            radius_m,
            start_angle_deg,
            sweep_deg,
            speed_mps,
            ..
        } => {
            check(
                finite(centre_m) && start_angle_deg.is_finite(),
                "trajectory: centre_m and start_angle_deg must be finite".to_owned(),
            );
            check(
                radius_m.is_finite() && *radius_m >= 0.01 && *radius_m <= 1e5,
                format!("trajectory.radius_m = {radius_m}: must be within 0.01..=1e5 m"),
            );
            check(
                sweep_deg.is_finite() && *sweep_deg > 0.0 && *sweep_deg <= 360.0 * 1000.0,
                format!("trajectory.sweep_deg = {sweep_deg}: must be > 0 (and at most 1000 turns)"),
            );
            check(
                speed_mps.is_finite() && *speed_mps >= 1e-3 && *speed_mps <= 10.0,
                format!("trajectory.speed_mps = {speed_mps}: must be within 0.001..=10 m/s"),
            );
        }
        Trajectory::Lemniscate {
            centre_m,
            a_m,
            rate_radps,
            phase0_rad,
            turns,
            rot_deg,
        } => {
            check(
                finite(centre_m) && phase0_rad.is_finite() && rot_deg.is_finite(),
                "trajectory: centre_m, phase0_rad and rot_deg must be finite".to_owned(),
            );
            check(
                a_m.is_finite() && *a_m >= 0.01 && *a_m <= 1e5,
                format!("trajectory.a_m = {a_m}: must be within 0.01..=1e5 m"),
            );
            check(
                rate_radps.is_finite() && rate_radps.abs() >= 1e-4 && rate_radps.abs() <= 10.0,
                format!(
                    "trajectory.rate_radps = {rate_radps}: |rate| must be within 1e-4..=10 rad/s"
                ),
            );
            check(
                turns.is_finite() && *turns > 0.0 && *turns <= 1000.0,
                format!("trajectory.turns = {turns}: must be within (0, 1000]"),
            );
        }
        Trajectory::Waypoints {
            points_m,
            speed_mps,
        } => {
            check(
                (2..=10_000).contains(&points_m.len()),
                format!(
                    "trajectory.points_m: {} points, need 2..=10000",
                    points_m.len()
                ),
            );
            check(
                points_m.iter().all(|p| finite(p)),
                "trajectory.points_m: every point must be finite, within ±1e6 m".to_owned(),
            );
            check(
                points_m
                    .windows(2)
                    .all(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]) > 1e-3),
                "trajectory.points_m: consecutive points must be at least 1 mm apart".to_owned(),
            );
            check(
                speed_mps.is_finite() && *speed_mps >= 1e-3 && *speed_mps <= 10.0,
                format!("trajectory.speed_mps = {speed_mps}: must be within 0.001..=10 m/s"),
            );
        }
    }
}

fn validate_gains(g: &Gains, check: &mut impl FnMut(bool, String)) {
    check(
        g.zeta.is_finite() && g.zeta > 0.0 && g.zeta < 1.0,
        format!("gains.zeta = {}: must be within (0, 1)", g.zeta),
    );
    for (name, v) in [
        ("g", g.g),
        ("k_v", g.k_v),
        ("k_w", g.k_w),
        ("gamma", g.gamma),
        ("alpha", g.alpha),
    ] {
        check(
            v.is_finite() && v > 0.0 && v <= 1e6,
            format!("gains.{name} = {v}: must be > 0 (and at most 1e6)"),
        );
    }
    for (name, v) in [
        ("k_ij", g.k_ij),
        ("kappa", g.kappa),
        ("hold_speed_mps", g.hold_speed_mps),
    ] {
        check(
            v.is_finite() && (0.0..=1e6).contains(&v),
            format!("gains.{name} = {v}: must be ≥ 0 (and at most 1e6)"),
        );
    }
}

/// The adaptation law's gains, scenario-wide and per robot (model.md §10): Γ ≥ 0 and
/// λ ≥ 0, finite; and the leak's own explicit step, Γ_k λ dt, must not overshoot σ̂₀.
fn validate_adaptation(s: &Scenario, check: &mut impl FnMut(bool, String)) {
    let mut law = |what: &str, gain: &[f64; 4], leak: f64| {
        check(
            gain.iter()
                .all(|g| g.is_finite() && (0.0..=1e6).contains(g)),
            format!("{what}adaptation_gain = {gain:?}: every Γ must be within 0..=1e6"),
        );
        check(
            leak.is_finite() && (0.0..=1e3).contains(&leak),
            format!("{what}adaptation_leak = {leak}: λ must be within 0..=1000"),
        );
        let fastest = gain.iter().fold(0.0f64, |m, g| m.max(*g)) * leak * s.dt_s;
        check(
            !fastest.is_finite() || fastest <= 1.0,
            format!(
                "{what}adaptation_gain × adaptation_leak × dt_s = {fastest}: must be ≤ 1 (the leak's step must not overshoot the starting model); lower Γ or λ"
            ),
        );
    };
    let g = &s.gains;
    law("gains.", &g.adaptation_gain, g.adaptation_leak);
    for r in &s.robots {
        if r.adaptation_gain.is_some() || r.adaptation_leak.is_some() {
            law(
                &format!("robot {}: ", r.id),
                &r.adaptation_gain.unwrap_or(g.adaptation_gain),
                r.adaptation_leak.unwrap_or(g.adaptation_leak),
            );
        }
    }
}

fn validate_base(what: &str, b: &Base, check: &mut impl FnMut(bool, String)) {
    let meaningful = |s: &[f64; 4]| {
        SIGMA_TIME_S.contains(&s[0])
            && SIGMA_TIME_S.contains(&s[1])
            && SIGMA_GAIN.contains(&s[2])
            && SIGMA_GAIN.contains(&s[3])
    };
    check(
        meaningful(&b.sigma),
        format!(
            "{what}.sigma = {:?}: σ1, σ2 must be within 0.001..=100 s and σ3, σ4 within 0.1..=10",
            b.sigma
        ),
    );
    if let Some(s) = &b.sigma_hat {
        check(
            meaningful(s),
            format!(
                "{what}.sigma_hat = {s:?}: σ̂1, σ̂2 must be within 0.001..=100 s and σ̂3, σ̂4 within 0.1..=10"
            ),
        );
    }
    check(
        b.v_max_mps.is_finite() && b.v_max_mps > 0.0 && b.v_max_mps <= 100.0,
        format!(
            "{what}.v_max_mps = {}: must be within (0, 100] m/s",
            b.v_max_mps
        ),
    );
    check(
        b.w_max_radps.is_finite() && b.w_max_radps > 0.0 && b.w_max_radps <= 1000.0,
        format!(
            "{what}.w_max_radps = {}: must be within (0, 1000] rad/s",
            b.w_max_radps
        ),
    );
    check(
        b.efficiency.is_finite() && b.efficiency > 0.0 && b.efficiency <= 1.0,
        format!(
            "{what}.efficiency = {}: must be within (0, 1]",
            b.efficiency
        ),
    );
    check(
        b.cmd_timeout_s.is_finite() && b.cmd_timeout_s > 0.0 && b.cmd_timeout_s <= 60.0,
        format!(
            "{what}.cmd_timeout_s = {}: must be within (0, 60] s",
            b.cmd_timeout_s
        ),
    );
}
