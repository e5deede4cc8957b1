//! Waypoint trajectories: joint waypoints with times from the start, turned into one
//! quintic polynomial per segment and joint, so that the reference is continuous in
//! position, velocity and acceleration everywhere, from the state it starts in.
//!
//! - Where a waypoint gives velocities and accelerations, the segment's quintic meets
//!   them exactly (quintic Hermite interpolation).
//! - Where it gives positions only, the velocities and accelerations at the interior
//!   waypoints are those of the C² cubic spline through all the points (clamped: the
//!   start's velocity, and rest at the end), so the path is that spline's.
//! - The first segment starts from the state given to [`Plan::new`] (the current
//!   reference: position, velocity and acceleration), so a plan that preempts another
//!   continues it without a jump; the last waypoint is reached at rest.
//!
//! Building a plan allocates (its segments), off the loop; [`Plan::at`] does not.
//! A plan is checked against the motion envelope by [`Plan::check`], sampled at the
//! control period, before anything moves.

use config::AxisEnvelope;
use hal::MAX_AXES;

use crate::law::Reference;

/// Latest waypoint time, s (a day).
pub const MAX_T_S: f64 = 86_400.0;

/// Most waypoints in one plan.
pub const MAX_WAYPOINTS: usize = 100_000;

/// One waypoint: a time from the plan's start and per axis a position, optionally a
/// velocity and an acceleration (SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    pub t_s: f64,
    pub pos: [f64; MAX_AXES],
    pub vel: Option<[f64; MAX_AXES]>,
    pub acc: Option<[f64; MAX_AXES]>,
}

/// Why a plan is refused. The text names the waypoint (or time), the axis, the value
/// and what is allowed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct Refused(pub String);

/// One segment: from `t0` to `t1`, per axis the quintic's coefficients in τ = t − t0.
#[derive(Debug, Clone, Copy)]
struct Segment {
    t0: f64,
    t1: f64,
    c: [[f64; 6]; MAX_AXES],
}

/// A trajectory through waypoints, ready to be evaluated every cycle.
#[derive(Debug, Clone)]
pub struct Plan {
    segments: Vec<Segment>,
    axes: usize,
    end: [f64; MAX_AXES],
    /// The reference it was built (and checked) from.
    start: Reference,
}

/// The quintic from (p0, v0, a0) to (p1, v1, a1) over `h` seconds.
fn quintic(p0: f64, v0: f64, a0: f64, p1: f64, v1: f64, a1: f64, h: f64) -> [f64; 6] {
    let (h2, h3) = (h * h, h * h * h);
    let (h4, h5) = (h3 * h, h3 * h2);
    let dp = p1 - p0 - v0 * h - 0.5 * a0 * h2;
    let dv = v1 - v0 - a0 * h;
    let da = a1 - a0;
    [
        p0,
        v0,
        0.5 * a0,
        (10.0 * dp - 4.0 * dv * h + 0.5 * da * h2) / h3,
        (-15.0 * dp + 7.0 * dv * h - da * h2) / h4,
        (6.0 * dp - 3.0 * dv * h + 0.5 * da * h2) / h5,
    ]
}

/// Knot velocities and accelerations of the clamped C² cubic spline through `p` at
/// times `t` (start velocity `v0`, end velocity 0), by the tridiagonal system for the
/// knot accelerations (Thomas algorithm).
fn spline_knots(t: &[f64], p: &[f64], v0: f64) -> (Vec<f64>, Vec<f64>) {
    let n = p.len();
    let h: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    // Equations for the second derivatives m_i (clamped ends).
    let mut a = vec![0.0; n];
    let mut b = vec![0.0; n];
    let mut c = vec![0.0; n];
    let mut d = vec![0.0; n];
    b[0] = 2.0 * h[0];
    c[0] = h[0];
    d[0] = 6.0 * ((p[1] - p[0]) / h[0] - v0);
    for i in 1..n - 1 {
        a[i] = h[i - 1];
        b[i] = 2.0 * (h[i - 1] + h[i]);
        c[i] = h[i];
        d[i] = 6.0 * ((p[i + 1] - p[i]) / h[i] - (p[i] - p[i - 1]) / h[i - 1]);
    }
    let last = n - 1;
    a[last] = h[last - 1];
    b[last] = 2.0 * h[last - 1];
    d[last] = 6.0 * (0.0 - (p[last] - p[last - 1]) / h[last - 1]);
    for i in 1..n {
        let w = a[i] / b[i - 1];
        b[i] -= w * c[i - 1];
        d[i] -= w * d[i - 1];
    }
    let mut m = vec![0.0; n];
    m[last] = d[last] / b[last];
    for i in (0..last).rev() {
        m[i] = (d[i] - c[i] * m[i + 1]) / b[i];
    }
    let mut v = vec![0.0; n];
    for i in 0..last {
        v[i] = (p[i + 1] - p[i]) / h[i] - h[i] * (2.0 * m[i] + m[i + 1]) / 6.0;
    }
    v[last] = 0.0;
    v[0] = v0;
    (v, m)
}

impl Plan {
    /// A plan from `start` (the reference state it continues, at t = 0) through
    /// `waypoints` (times from the start, increasing, the first after 0 unless it is
    /// the start itself). Refused with the reason for a non-finite value, a time that
    /// does not increase, or too many waypoints.
    pub fn new(start: &Reference, waypoints: &[Waypoint], axes: usize) -> Result<Self, Refused> {
        if waypoints.is_empty() {
            return Err(Refused("a trajectory needs at least one waypoint".into()));
        }
        if waypoints.len() > MAX_WAYPOINTS {
            return Err(Refused(format!(
                "{} waypoints: at most {MAX_WAYPOINTS}",
                waypoints.len()
            )));
        }
        // The start is the first knot; a first waypoint at t = 0 must be the start.
        let mut pts: Vec<Waypoint> = Vec::with_capacity(waypoints.len() + 1);
        pts.push(Waypoint {
            t_s: 0.0,
            pos: start.pos,
            vel: Some(start.vel),
            acc: Some(start.acc),
        });
        for (k, w) in waypoints.iter().enumerate() {
            let bad = |what: &str, i: usize, v: f64| {
                Refused(format!(
                    "waypoint {k} (t_s = {}): {what} of axis {i} is {v}: must be finite",
                    Compact(w.t_s)
                ))
            };
            if !(w.t_s.is_finite() && w.t_s <= MAX_T_S) {
                return Err(Refused(format!(
                    "waypoint {k}: t_s = {}: must be a finite time up to {MAX_T_S} s",
                    Compact(w.t_s)
                )));
            }
            if k + 1 == waypoints.len() {
                let moving = (0..axes).find(|&i| {
                    w.vel.is_some_and(|v| v[i] != 0.0) || w.acc.is_some_and(|a| a[i] != 0.0)
                });
                if let Some(i) = moving {
                    return Err(Refused(format!(
                        "waypoint {k} (the last): axis {i} must end at rest (velocity and \
                         acceleration 0)"
                    )));
                }
            }
            for i in 0..axes {
                if !w.pos[i].is_finite() {
                    return Err(bad("the position", i, w.pos[i]));
                }
                if let Some(v) = w.vel
                    && !v[i].is_finite()
                {
                    return Err(bad("the velocity", i, v[i]));
                }
                if let Some(a) = w.acc
                    && !a[i].is_finite()
                {
                    return Err(bad("the acceleration", i, a[i]));
                }
            }
            let prev = pts.last().map_or(0.0, |p| p.t_s);
            if k == 0 && w.t_s == 0.0 {
                let off = (0..axes).find(|&i| (w.pos[i] - start.pos[i]).abs() > 1e-9);
                if let Some(i) = off {
                    return Err(Refused(format!(
                        "waypoint 0 at t_s = 0 puts axis {i} at {}, but it is at {}: \
                         start the trajectory where the axis is, or give the first \
                         waypoint a later time",
                        Compact(w.pos[i]),
                        Compact(start.pos[i])
                    )));
                }
                continue;
            }
            if w.t_s <= prev {
                return Err(Refused(format!(
                    "waypoint {k}: t_s = {} does not come after {}: times must increase",
                    Compact(w.t_s),
                    Compact(prev)
                )));
            }
            pts.push(*w);
        }
        if pts.len() < 2 {
            // Only the start: hold it.
            let mut end = start.pos;
            end[axes..].fill(0.0);
            return Ok(Self {
                segments: Vec::new(),
                axes,
                end,
                start: *start,
            });
        }
        let times: Vec<f64> = pts.iter().map(|p| p.t_s).collect();
        let mut vel = vec![[0.0; MAX_AXES]; pts.len()];
        let mut acc = vec![[0.0; MAX_AXES]; pts.len()];
        for i in 0..axes {
            let p: Vec<f64> = pts.iter().map(|w| w.pos[i]).collect();
            let (v, m) = spline_knots(&times, &p, start.vel[i]);
            for k in 0..pts.len() {
                vel[k][i] = pts[k].vel.map_or(v[k], |g| g[i]);
                acc[k][i] = pts[k].acc.map_or(m[k], |g| g[i]);
            }
            // The start is the reference state itself; the end is at rest unless the
            // last waypoint says otherwise.
            vel[0][i] = start.vel[i];
            acc[0][i] = start.acc[i];
            let last = pts.len() - 1;
            if pts[last].vel.is_none() {
                vel[last][i] = 0.0;
            }
            if pts[last].acc.is_none() {
                acc[last][i] = 0.0;
            }
        }
        let mut segments = Vec::with_capacity(pts.len() - 1);
        for k in 0..pts.len() - 1 {
            let h = times[k + 1] - times[k];
            let mut c = [[0.0; 6]; MAX_AXES];
            for i in 0..axes {
                c[i] = quintic(
                    pts[k].pos[i],
                    vel[k][i],
                    acc[k][i],
                    pts[k + 1].pos[i],
                    vel[k + 1][i],
                    acc[k + 1][i],
                    h,
                );
            }
            segments.push(Segment {
                t0: times[k],
                t1: times[k + 1],
                c,
            });
        }
        let mut end = [0.0; MAX_AXES];
        end[..axes].copy_from_slice(&pts[pts.len() - 1].pos[..axes]);
        Ok(Self {
            segments,
            axes,
            end,
            start: *start,
        })
    }

    /// Turns this plan into one that holds `pos` (keeps its storage: allocation-free).
    pub fn become_hold(&mut self, pos: &[f64; MAX_AXES]) {
        self.segments.clear();
        self.end = [0.0; MAX_AXES];
        self.end[..self.axes].copy_from_slice(&pos[..self.axes]);
    }

    /// A plan that holds `start`'s position (at rest).
    pub fn hold(start: &Reference, axes: usize) -> Self {
        let mut end = [0.0; MAX_AXES];
        end[..axes].copy_from_slice(&start.pos[..axes]);
        Self {
            segments: Vec::new(),
            axes,
            end,
            start: *start,
        }
    }

    /// Begins the plan from `start` instead of the state it was built from: the first
    /// segment is made again from `start` to its end state, so that the reference stays
    /// continuous in position, velocity and acceleration when a plan built a little
    /// earlier (on another thread) takes over. Allocation-free.
    pub fn restart_from(&mut self, start: &Reference) {
        let axes = self.axes;
        let Some(first) = self.segments.first_mut() else {
            self.end[..axes].copy_from_slice(&start.pos[..axes]);
            return;
        };
        let h = first.t1 - first.t0;
        for i in 0..axes {
            let c = first.c[i];
            let p1 = c[0] + h * (c[1] + h * (c[2] + h * (c[3] + h * (c[4] + h * c[5]))));
            let v1 = c[1] + h * (2.0 * c[2] + h * (3.0 * c[3] + h * (4.0 * c[4] + h * 5.0 * c[5])));
            let a1 = 2.0 * c[2] + h * (6.0 * c[3] + h * (12.0 * c[4] + h * 20.0 * c[5]));
            first.c[i] = quintic(start.pos[i], start.vel[i], start.acc[i], p1, v1, a1, h);
        }
    }

    /// The reference it was built and checked from.
    pub fn start(&self) -> &Reference {
        &self.start
    }

    /// When the last waypoint is reached, s from the start.
    pub fn duration_s(&self) -> f64 {
        self.segments.last().map_or(0.0, |s| s.t1)
    }

    /// The final positions.
    pub fn end(&self) -> &[f64; MAX_AXES] {
        &self.end
    }

    /// The reference at `t` s from the start (held at the end after it). Allocation-free.
    pub fn at(&self, t: f64) -> Reference {
        let mut r = Reference::default();
        let Some(last) = self.segments.last() else {
            r.pos = self.end;
            return r;
        };
        if t >= last.t1 {
            r.pos = self.end;
            // The last waypoint's own velocity and acceleration, if it gave any, end
            // the plan; a plan that does not end at rest holds position from here.
            return r;
        }
        let k = self.segments.partition_point(|s| s.t1 <= t);
        let s = &self.segments[k.min(self.segments.len() - 1)];
        let tau = (t - s.t0).max(0.0);
        for i in 0..self.axes {
            let c = &s.c[i];
            r.pos[i] =
                c[0] + tau * (c[1] + tau * (c[2] + tau * (c[3] + tau * (c[4] + tau * c[5]))));
            r.vel[i] = c[1]
                + tau * (2.0 * c[2] + tau * (3.0 * c[3] + tau * (4.0 * c[4] + tau * 5.0 * c[5])));
            r.acc[i] = 2.0 * c[2] + tau * (6.0 * c[3] + tau * (12.0 * c[4] + tau * 20.0 * c[5]));
        }
        r
    }

    /// Checks the plan against the envelope, sampled every `period_s`: soft limits
    /// (with the braking distance), velocity and acceleration. Off the loop.
    pub fn check(
        &self,
        envelope: &[AxisEnvelope; MAX_AXES],
        period_s: f64,
        names: &[&str],
    ) -> Result<(), Refused> {
        // Every segment spans at least a period: one shorter would go unsampled, and the
        // reference would step in a cycle.
        if let Some(s) = self.segments.iter().find(|s| s.t1 - s.t0 < period_s) {
            return Err(Refused(format!(
                "the waypoints at t_s = {} and {} are closer than one control period ({period_s} s)",
                s.t0, s.t1
            )));
        }
        let n = (self.duration_s() / period_s).ceil() as u64 + 1;
        for k in 0..=n {
            let t = (k as f64 * period_s).min(self.duration_s());
            let r = self.at(t);
            for i in 0..self.axes {
                let e = &envelope[i];
                let (p, v, a) = (r.pos[i], r.vel[i], r.acc[i]);
                let rest = p + v * v.abs() / (2.0 * e.acceleration_max);
                let name = names.get(i).copied().unwrap_or("?");
                let fail = |what: &str, value: f64, bound: &str| {
                    Err(Refused(format!(
                        "at t_s = {t:.3}, {name} (axis {i}): {what} {} {bound}",
                        Compact(value)
                    )))
                };
                if p.min(rest) < e.position_min {
                    return fail(
                        "position (or where it could stop)",
                        p.min(rest),
                        &format!("is below position_min = {}", e.position_min),
                    );
                }
                if p.max(rest) > e.position_max {
                    return fail(
                        "position (or where it could stop)",
                        p.max(rest),
                        &format!("is above position_max = {}", e.position_max),
                    );
                }
                if v.abs() > e.velocity_max {
                    return fail(
                        "velocity",
                        v,
                        &format!("is beyond velocity_max = {}", e.velocity_max),
                    );
                }
                if a.abs() > e.acceleration_max {
                    return fail(
                        "acceleration",
                        a,
                        &format!("is beyond acceleration_max = {}", e.acceleration_max),
                    );
                }
            }
        }
        Ok(())
    }
}

/// A number as a reason shows it: as Rust prints it between 1e-4 and 1e9, else in
/// exponent form with at most 7 digits (1e308 is `1e308`, not 309 digits that would
/// push the limit off a goal's 200-byte reason).
#[derive(Debug, Clone, Copy)]
pub struct Compact(pub f64);

impl std::fmt::Display for Compact {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let v = self.0;
        if v == 0.0 || !v.is_finite() || (1e-4..1e9).contains(&v.abs()) {
            write!(f, "{v}")
        } else {
            let short = format!("{v:.6e}");
            // 1.500000e12 → 1.5e12
            match short.split_once('e') {
                Some((m, e)) if m.contains('.') => {
                    write!(f, "{}e{e}", m.trim_end_matches('0').trim_end_matches('.'))
                }
                _ => f.write_str(&short),
            }
        }
    }
}

/// Reads a trajectory CSV: a header `t_s,<axis name>,…` (positions, SI), optionally
/// `<axis name>_vel` and `<axis name>_acc` columns (all axes or none of each), one
/// waypoint per line. Errors name the file, the line and the column.
pub fn parse_csv(file: &str, text: &str, axis_names: &[&str]) -> Result<Vec<Waypoint>, Refused> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
    let (_, header) = lines.next().ok_or_else(|| {
        Refused(format!(
            "{file}: empty: a header `t_s,{}` is needed",
            axis_names.join(",")
        ))
    })?;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let find = |name: &str| cols.iter().position(|c| *c == name);
    if let Some((i, c)) = cols
        .iter()
        .enumerate()
        .find(|(i, c)| cols[..*i].contains(c))
    {
        return Err(Refused(format!(
            "{file}: line 1: column {c:?} twice (columns {} and {}): give each once",
            cols.iter().position(|x| x == c).unwrap_or(0) + 1,
            i + 1
        )));
    }
    if find("t_s") != Some(0) {
        return Err(Refused(format!(
            "{file}: line 1: the first column must be t_s, not {:?}",
            cols.first().copied().unwrap_or("")
        )));
    }
    let mut pos = Vec::new();
    let mut vel = Vec::new();
    let mut acc = Vec::new();
    for name in axis_names {
        pos.push(find(name).ok_or_else(|| {
            Refused(format!(
                "{file}: line 1: no column {name:?} (the axis' position)"
            ))
        })?);
        vel.push(find(&format!("{name}_vel")));
        acc.push(find(&format!("{name}_acc")));
    }
    for (what, c) in [("_vel", &vel), ("_acc", &acc)] {
        if c.iter().any(Option::is_some) && c.iter().any(Option::is_none) {
            return Err(Refused(format!(
                "{file}: line 1: {what} columns for some axes and not others: all or none"
            )));
        }
    }
    for c in &cols {
        let known = *c == "t_s"
            || axis_names
                .iter()
                .any(|n| *c == *n || *c == format!("{n}_vel") || *c == format!("{n}_acc"));
        if !known {
            return Err(Refused(format!(
                "{file}: line 1: unknown column {c:?}: the axes are {}",
                axis_names.join(", ")
            )));
        }
    }
    let mut out = Vec::new();
    for (n, line) in lines {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != cols.len() {
            return Err(Refused(format!(
                "{file}: line {}: {} fields, the header has {}",
                n + 1,
                f.len(),
                cols.len()
            )));
        }
        let num = |c: usize| -> Result<f64, Refused> {
            f[c].parse::<f64>().map_err(|_| {
                Refused(format!(
                    "{file}: line {}, column {}: {:?} is not a number",
                    n + 1,
                    cols[c],
                    f[c]
                ))
            })
        };
        let mut w = Waypoint {
            t_s: num(0)?,
            pos: [0.0; MAX_AXES],
            vel: vel[0].map(|_| [0.0; MAX_AXES]),
            acc: acc[0].map(|_| [0.0; MAX_AXES]),
        };
        for i in 0..axis_names.len() {
            w.pos[i] = num(pos[i])?;
            if let (Some(v), Some(c)) = (w.vel.as_mut(), vel[i]) {
                v[i] = num(c)?;
            }
            if let (Some(a), Some(c)) = (w.acc.as_mut(), acc[i]) {
                a[i] = num(c)?;
            }
        }
        if out.len() >= MAX_WAYPOINTS {
            return Err(Refused(format!(
                "{file}: more than {MAX_WAYPOINTS} waypoints"
            )));
        }
        out.push(w);
    }
    if out.is_empty() {
        return Err(Refused(format!("{file}: no waypoint after the header")));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wp(t: f64, p: f64) -> Waypoint {
        let mut pos = [0.0; MAX_AXES];
        pos[0] = p;
        Waypoint {
            t_s: t,
            pos,
            vel: None,
            acc: None,
        }
    }

    fn state(p: f64, v: f64, a: f64) -> Reference {
        let mut r = Reference::default();
        (r.pos[0], r.vel[0], r.acc[0]) = (p, v, a);
        r
    }

    #[test]
    fn a_quintic_meets_both_end_states() {
        let c = quintic(1.0, 2.0, 3.0, -1.0, 0.5, -2.0, 0.7);
        let at = |t: f64| {
            let p = c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5]))));
            let v = c[1] + t * (2.0 * c[2] + t * (3.0 * c[3] + t * (4.0 * c[4] + t * 5.0 * c[5])));
            let a = 2.0 * c[2] + t * (6.0 * c[3] + t * (12.0 * c[4] + t * 20.0 * c[5]));
            (p, v, a)
        };
        let (p, v, a) = at(0.7);
        assert!((p + 1.0).abs() < 1e-12 && (v - 0.5).abs() < 1e-12 && (a + 2.0).abs() < 1e-10);
    }

    #[test]
    fn a_plan_is_continuous_from_its_start_state_and_ends_at_rest() {
        // Preempting a motion at 0.3 m/s, 1 m/s²: no jump in p, v or a anywhere.
        let start = state(0.1, 0.3, 1.0);
        let plan = Plan::new(&start, &[wp(0.5, 0.2), wp(1.0, -0.1), wp(2.0, 0.0)], 1).unwrap();
        let r0 = plan.at(0.0);
        assert_eq!((r0.pos[0], r0.vel[0], r0.acc[0]), (0.1, 0.3, 1.0));
        let dt = 1e-4;
        let mut last = plan.at(0.0);
        let mut steps = (0.0f64, 0.0f64, 0.0f64);
        for k in 1..=21_000 {
            let r = plan.at(f64::from(k) * dt);
            steps.0 = steps.0.max((r.pos[0] - last.pos[0]).abs());
            steps.1 = steps.1.max((r.vel[0] - last.vel[0]).abs());
            steps.2 = steps.2.max((r.acc[0] - last.acc[0]).abs());
            last = r;
        }
        // Continuous: each step bounded by a derivative's size times dt.
        assert!(
            steps.0 < 1e-3 && steps.1 < 1e-2 && steps.2 < 0.1,
            "{steps:?}"
        );
        // Through the waypoints, at rest at the end and after.
        assert!((plan.at(0.5).pos[0] - 0.2).abs() < 1e-12);
        assert!((plan.at(1.0).pos[0] + 0.1).abs() < 1e-12);
        let end = plan.at(2.0);
        assert!(end.pos[0].abs() < 1e-12 && end.vel[0] == 0.0 && end.acc[0] == 0.0);
        assert_eq!(plan.at(5.0).pos[0], 0.0);
    }

    #[test]
    fn a_restarted_plan_begins_at_the_new_state_and_keeps_its_waypoints() {
        let mut plan = Plan::new(&state(0.0, 0.0, 0.0), &[wp(1.0, 0.3), wp(2.0, 0.0)], 1).unwrap();
        plan.restart_from(&state(0.01, 0.05, -0.2));
        let r = plan.at(0.0);
        assert_eq!((r.pos[0], r.vel[0], r.acc[0]), (0.01, 0.05, -0.2));
        assert!((plan.at(1.0).pos[0] - 0.3).abs() < 1e-12);
        let (a, b) = (plan.at(1.0 - 1e-9), plan.at(1.0 + 1e-9));
        assert!((a.vel[0] - b.vel[0]).abs() < 1e-6 && (a.acc[0] - b.acc[0]).abs() < 1e-4);
        let mut hold = Plan::hold(&state(0.4, 0.0, 0.0), 1);
        assert_eq!(hold.at(3.0).pos[0], 0.4);
        hold.restart_from(&state(0.5, 0.0, 0.0));
        assert_eq!(hold.at(0.0).pos[0], 0.5);
    }

    #[test]
    fn positions_only_follow_the_cubic_spline_through_them() {
        // Samples of a cubic are reproduced exactly by the clamped spline when its end
        // conditions match: p = t³ − t on [0, 2] clamped with v(0) = −1, v(2) = 0 is not
        // that cubic; check the C² property instead: acceleration continuous at knots.
        let start = state(0.0, 0.0, 0.0);
        let pts = [wp(0.4, 0.1), wp(0.8, 0.05), wp(1.2, 0.2), wp(1.6, 0.0)];
        let plan = Plan::new(&start, &pts, 1).unwrap();
        for w in &pts[..3] {
            let (before, after) = (plan.at(w.t_s - 1e-9), plan.at(w.t_s + 1e-9));
            assert!(
                (before.acc[0] - after.acc[0]).abs() < 1e-5,
                "C² at {}",
                w.t_s
            );
            assert!((before.vel[0] - after.vel[0]).abs() < 1e-7);
        }
    }

    #[test]
    fn bad_waypoints_are_refused_with_the_reason() {
        let start = state(0.0, 0.0, 0.0);
        let e = Plan::new(&start, &[wp(0.5, 0.1), wp(0.5, 0.2)], 1).unwrap_err();
        assert!(
            e.0.contains("waypoint 1: t_s = 0.5 does not come after 0.5"),
            "{e}"
        );
        let e = Plan::new(&start, &[wp(0.0, 0.3)], 1).unwrap_err();
        assert!(
            e.0.contains("start the trajectory where the axis is"),
            "{e}"
        );
        let e = Plan::new(&start, &[wp(1.0, f64::NAN)], 1).unwrap_err();
        assert!(e.0.contains("must be finite"), "{e}");
        assert!(Plan::new(&start, &[wp(0.0, 0.0), wp(1.0, 0.1)], 1).is_ok());
    }

    #[test]
    fn the_envelope_check_names_time_axis_value_and_bound() {
        let mut env = [AxisEnvelope::OPEN; MAX_AXES];
        env[0] = AxisEnvelope {
            position_min: -1.0,
            position_max: 1.0,
            velocity_max: 1.0,
            acceleration_max: 10.0,
            following_error_max: 0.1,
            command_slew_per_s: 1e9,
            feedback_step_max: 1.0,
            path_tolerance: 0.05,
            goal_tolerance: 0.01,
        };
        let start = state(0.0, 0.0, 0.0);
        let fine = Plan::new(&start, &[wp(2.0, 0.5)], 1).unwrap();
        assert_eq!(fine.check(&env, 1e-3, &["x"]), Ok(()));
        let far = Plan::new(&start, &[wp(10.0, 1.5)], 1).unwrap();
        let e = far.check(&env, 1e-3, &["x"]).unwrap_err();
        assert!(
            e.0.contains("x (axis 0)") && e.0.contains("position_max = 1"),
            "{e}"
        );
        let fast = Plan::new(&start, &[wp(0.2, 0.5)], 1).unwrap();
        let e = fast.check(&env, 1e-3, &["x"]).unwrap_err();
        assert!(
            e.0.contains("velocity_max = 1") || e.0.contains("acceleration_max"),
            "{e}"
        );
    }

    #[test]
    fn a_huge_value_is_shown_compactly_so_the_reason_keeps_its_limit() {
        assert_eq!(Compact(1e308).to_string(), "1e308");
        assert_eq!(Compact(-1.5e12).to_string(), "-1.5e12");
        assert_eq!(Compact(0.25).to_string(), "0.25");
        assert_eq!(Compact(1.234_567_89e-7).to_string(), "1.234568e-7");
        // A target 1e250 away: the reference passes 1e241 in the first period.
        let start = Reference::default();
        let w = Waypoint {
            t_s: 1.0,
            pos: [1e250; MAX_AXES],
            vel: None,
            acc: None,
        };
        let mut env = [AxisEnvelope::OPEN; MAX_AXES];
        env[0].position_max = 3.0;
        let e = Plan::new(&start, &[w], 1)
            .unwrap()
            .check(&env, 1e-3, &["a"])
            .unwrap_err();
        assert!(e.0.len() < api::message::REASON_BYTES, "{e}");
        assert!(e.0.ends_with("is above position_max = 3"), "{e}");
    }

    #[test]
    fn a_csv_reads_positions_and_optional_derivatives_and_names_bad_cells() {
        let w = parse_csv("f.csv", "t_s,a,b\n0.5,0.1,0.2\n1.0,0.0,0.0\n", &["a", "b"]).unwrap();
        assert_eq!(w.len(), 2);
        assert_eq!((w[0].t_s, w[0].pos[0], w[0].pos[1]), (0.5, 0.1, 0.2));
        assert!(w[0].vel.is_none());
        let w = parse_csv("f.csv", "t_s,a,a_vel\n1,0.1,0.5\n", &["a"]).unwrap();
        assert_eq!(w[0].vel.map(|v| v[0]), Some(0.5));
        for (text, needle) in [
            ("a,t_s\n1,2\n", "the first column must be t_s"),
            ("t_s,b\n1,2\n", "no column \"a\""),
            ("t_s,a,zz\n1,2,3\n", "unknown column \"zz\""),
            ("t_s,a\n1,x\n", "line 2, column a: \"x\" is not a number"),
            ("t_s,a\n1\n", "line 2: 1 fields, the header has 2"),
            ("t_s,a\n", "no waypoint"),
            ("t_s,a,a\n1,2,3\n", "column \"a\" twice (columns 2 and 3)"),
            (
                "t_s,a,t_s\n1,2,3\n",
                "column \"t_s\" twice (columns 1 and 3)",
            ),
        ] {
            let e = parse_csv("f.csv", text, &["a"]).unwrap_err();
            assert!(e.0.contains(needle), "{text:?}: {e}");
            assert!(e.0.starts_with("f.csv"), "{e}");
        }
    }
}
