//! The haptic loop (docs/model.md §16): the device force at a few kHz from
//! a local model of the contact, refreshed by the global solve.
//!
//! A solid breast's step takes tens of milliseconds, a device wants a new
//! force every quarter millisecond. The global loop (`realtime.rs`) steps
//! the whole body at the rate it can hold and, after every step, publishes
//! what the contact looks like from the tool: the force at the tool centre
//! it solved for, the contact stiffness `K_tool = Nᵀ A⁻¹ N` (§16.1) and the
//! surface nodes around the tool. This thread turns each new device
//! position into a force from that, with no lock and no allocation, within
//! the force and rate limits of §10.1.

use crate::geometry::{Mat3, Vec3};

/// Default rate of the haptic loop, Hz: stiff contacts feel crisp from a
/// few kHz; a device's servo loop runs at 1 kHz or more.
pub const DEFAULT_HAPTIC_RATE_HZ: f64 = 4000.0;
/// Most surface nodes published around the tool for first contact.
pub const PATCH_CAPACITY: usize = 512;

/// What the global loop tells the haptic loop after each step.
#[derive(Clone, Debug)]
pub struct LocalContact {
    /// Global steps done when this was published.
    pub step: u64,
    /// The tool centre the step solved for, m (None: lifted).
    pub centre: Option<Vec3>,
    /// Tool radius, m.
    pub radius: f64,
    /// Force on the device at `centre`, N (the tissue's reaction).
    pub force: Vec3,
    /// `K_tool` (§16.1), N/m: `F(c) ≈ force - K_tool (c - centre)`.
    pub stiffness: Mat3,
    /// The step had nodes in contact: the linear model holds. Otherwise a
    /// first touch is detected on `patch` (§16.2).
    pub touching: bool,
    /// Surface positions near the tool, m (at most `PATCH_CAPACITY`).
    pub patch: Vec<Vec3>,
    /// `E* = E/(1-ν²)` of the tissue under a first touch, Pa (§16.2).
    pub contact_modulus: f64,
    /// The tool is the spring-coupled patch probe (§9): no local model, the
    /// force is the global loop's.
    pub coupled: bool,
    /// The global loop is halted on a fault (§10.2): no force.
    pub fault: bool,
}

impl LocalContact {
    pub fn new(radius: f64, contact_modulus: f64) -> Self {
        LocalContact {
            step: 0,
            centre: None,
            radius,
            force: Vec3::zeros(),
            stiffness: Mat3::zeros(),
            touching: false,
            patch: Vec::with_capacity(PATCH_CAPACITY),
            contact_modulus,
            coupled: false,
            fault: false,
        }
    }
}

/// The force on the device at `device` from the local model (§16.1-16.2),
/// N, before the limits of §10.1.
pub fn local_force(local: &LocalContact, device: Option<Vec3>) -> Vec3 {
    let Some(c) = device else { return Vec3::zeros() };
    if local.fault {
        return Vec3::zeros();
    }
    if local.coupled {
        return local.force;
    }
    match local.centre {
        Some(c0) if local.touching => touching_force(local, c0, c),
        _ => first_touch(local, c),
    }
}

/// §16.1: the force at `c` with the contact the step solved at `c0`.
/// Along the reaction's direction `n` the contact is Hertzian,
/// `F_n = F_0 (1 + s/δ)^{3/2}` with `s = -(c - c0)·n` the further depth and
/// `δ = 3 F_0 / (2 nᵀ K_tool n)`, which matches the step's force and
/// stiffness and is exact for a sphere on an elastic body (the linear
/// `F_0 + K s` under-reads a press and over-reads a release by the
/// stiffening a deeper contact brings); across it the linear `K_tool`.
/// Both parts derive from a potential: passive while the contact holds.
fn touching_force(local: &LocalContact, c0: Vec3, c: Vec3) -> Vec3 {
    let f0 = local.force.norm();
    let Some(n) = local.force.try_normalize(1e-300) else { return Vec3::zeros() };
    let dc = c - c0;
    let k = local.stiffness;
    let knn = n.dot(&(k * n));
    let s = -dc.dot(&n);
    let normal = if knn > 0.0 {
        let delta = 1.5 * f0 / knn;
        let ratio = 1.0 + s / delta;
        if ratio <= 0.0 {
            // Backed off past where the reaction vanishes: nothing pushes.
            return Vec3::zeros();
        }
        f0 * ratio * ratio.sqrt()
    } else {
        f0
    };
    let across = dc - n * dc.dot(&n);
    let tangential = -(k * across);
    normal * n + (tangential - n * tangential.dot(&n))
}

/// §16.2: a first touch before the global step has seen it, from the
/// surface around the tool as the last step left it: the deepest
/// penetration `δ` of a node into the sphere and Hertz's
/// `F = (4/3) E* √R δ^{3/2}` along the mean direction from the touched
/// nodes to the centre.
fn first_touch(local: &LocalContact, c: Vec3) -> Vec3 {
    let r = local.radius;
    let (mut deepest, mut dir) = (0.0f64, Vec3::zeros());
    for x in &local.patch {
        let d = c - x;
        let dist = d.norm();
        let pen = r - dist;
        if pen > 0.0 && dist > 1e-12 * r {
            deepest = deepest.max(pen);
            dir += pen * d / dist;
        }
    }
    if deepest <= 0.0 {
        return Vec3::zeros();
    }
    let n = dir.try_normalize(1e-300).unwrap_or_else(Vec3::zeros);
    (4.0 / 3.0) * local.contact_modulus * r.sqrt() * deepest.powf(1.5) * n
}

/// Fills `patch` with the surface positions within `reach` (m) of `c`,
/// nearest first when more than `PATCH_CAPACITY` are that close, of the
/// nodes with `movable[i]`: the body's contact (§14) takes only nodes that
/// can move, so a fixed node inside the tool must not be felt either (it
/// was: a fingertip pushed onto the held base felt a force for as long as
/// it stayed there while the body saw no contact). `scratch` holds
/// (distance², index) pairs; neither allocates once grown.
pub fn gather_patch(
    surface: &[Vec3],
    movable: &[bool],
    c: Vec3,
    reach: f64,
    scratch: &mut Vec<(f64, usize)>,
    patch: &mut Vec<Vec3>,
) {
    scratch.clear();
    let r2 = reach * reach;
    for (i, x) in surface.iter().enumerate() {
        let d2 = (x - c).norm_squared();
        if d2 < r2 && movable[i] {
            scratch.push((d2, i));
        }
    }
    if scratch.len() > PATCH_CAPACITY {
        scratch.select_nth_unstable_by(PATCH_CAPACITY - 1, |a, b| a.0.total_cmp(&b.0));
        scratch.truncate(PATCH_CAPACITY);
    }
    patch.clear();
    patch.extend(scratch.iter().map(|&(_, i)| surface[i]));
}

#[cfg(test)]
mod tests {
    use super::*;

    fn touching(stiffness: Mat3) -> LocalContact {
        LocalContact {
            centre: Some(Vec3::new(0.0, 0.0, 0.01)),
            force: Vec3::new(0.0, 0.0, 0.5),
            stiffness,
            touching: true,
            ..LocalContact::new(0.008, 3000.0 / (1.0 - 0.45f64.powi(2)))
        }
    }

    #[test]
    fn at_the_solved_centre_the_force_and_stiffness_are_the_global_ones() {
        let k = Mat3::from_diagonal(&Vec3::new(10.0, 10.0, 100.0));
        let local = touching(k);
        let c0 = Vec3::new(0.0, 0.0, 0.01);
        assert_eq!(local_force(&local, Some(c0)), Vec3::new(0.0, 0.0, 0.5));
        // The slope at the solved centre is -K_tool, by central differences.
        let h = 1e-7;
        for axis in 0..3 {
            let e = Vec3::ith(axis, h);
            let df = (local_force(&local, Some(c0 + e)) - local_force(&local, Some(c0 - e))) / (2.0 * h);
            let want = -(k * Vec3::ith(axis, 1.0));
            assert!((df - want).norm() < 1e-5 * k.norm(), "axis {axis}: {df:?} vs {want:?}");
        }
        assert_eq!(local_force(&local, None), Vec3::zeros());
        assert_eq!(local_force(&LocalContact { fault: true, ..local }, Some(c0)), Vec3::zeros());
    }

    #[test]
    fn a_hertzian_contact_is_followed_exactly_in_depth() {
        // F = a δ^{3/2} solved at δ0 = 2 mm: the published force and
        // stiffness are F0 = a δ0^{3/2}, K = (3/2) a δ0^{1/2} along z.
        let (a, d0) = (500.0f64, 0.002f64);
        let local = LocalContact {
            centre: Some(Vec3::zeros()),
            force: Vec3::new(0.0, 0.0, a * d0.powf(1.5)),
            stiffness: Mat3::from_diagonal(&Vec3::new(5.0, 5.0, 1.5 * a * d0.sqrt())),
            touching: true,
            ..LocalContact::new(0.008, 4000.0)
        };
        for d in [0.0005, 0.001, 0.003, 0.004] {
            let f = local_force(&local, Some(Vec3::new(0.0, 0.0, d0 - d)));
            let want = a * d.powf(1.5);
            assert!((f.z - want).abs() < 1e-12 * want.max(1e-12), "{d}: {} vs {want}", f.z);
        }
        // Off the surface (the tool backed out past δ0): nothing.
        assert_eq!(local_force(&local, Some(Vec3::new(0.0, 0.0, d0 + 1e-4))), Vec3::zeros());
    }

    #[test]
    fn a_first_touch_follows_hertz_on_the_frozen_surface() {
        // A flat surface z = 0 of nodes every 0.5 mm; the tool 1 mm into it.
        let mut local = LocalContact::new(0.008, 4000.0);
        for i in -20..=20 {
            for j in -20..=20 {
                local.patch.push(Vec3::new(i as f64 * 5e-4, j as f64 * 5e-4, 0.0));
            }
        }
        let c = Vec3::new(0.0, 0.0, 0.008 - 0.001);
        let f = local_force(&local, Some(c));
        let want = 4.0 / 3.0 * 4000.0 * 0.008f64.sqrt() * 0.001f64.powf(1.5);
        assert!((f.z - want).abs() < 1e-12 * want && f.x.abs() < 1e-12 && f.y.abs() < 1e-12, "{f:?} vs {want}");
        // Clear of the surface: nothing.
        assert_eq!(local_force(&local, Some(Vec3::new(0.0, 0.0, 0.0081))), Vec3::zeros());
    }

    #[test]
    fn the_linear_model_is_conservative_while_it_holds() {
        // A closed loop inside the contact with a symmetric K_tool does no net work.
        let k = Mat3::new(80.0, 5.0, -3.0, 5.0, 60.0, 2.0, -3.0, 2.0, 150.0);
        let local = touching(k);
        let c0 = local.centre.unwrap();
        let steps = 2000;
        let mut work = 0.0;
        let at = |t: f64| c0 + 1e-3 * Vec3::new((t).cos() - 1.0, (2.0 * t).sin(), -(t).sin().abs());
        for s in 0..steps {
            let (t0, t1) = (s as f64 / steps as f64 * std::f64::consts::TAU, (s + 1) as f64 / steps as f64 * std::f64::consts::TAU);
            let (a, b) = (at(t0), at(t1));
            let fm = local_force(&local, Some(0.5 * (a + b)));
            work += fm.dot(&(b - a));
        }
        assert!(work.abs() < 1e-9, "{work}");
    }

    #[test]
    fn the_patch_keeps_the_nearest_nodes_when_too_many_are_near() {
        let surface: Vec<Vec3> = (0..2000).map(|i| Vec3::new(i as f64 * 1e-4, 0.0, 0.0)).collect();
        let (mut scratch, mut patch) = (Vec::new(), Vec::new());
        let movable = vec![true; surface.len()];
        gather_patch(&surface, &movable, Vec3::zeros(), 1.0, &mut scratch, &mut patch);
        assert_eq!(patch.len(), PATCH_CAPACITY);
        assert!(patch.iter().all(|p| p.x < PATCH_CAPACITY as f64 * 1e-4));
        gather_patch(&surface, &movable, Vec3::zeros(), 1e-3, &mut scratch, &mut patch);
        assert_eq!(patch.len(), 10);
    }

    #[test]
    fn a_fixed_node_inside_the_tool_is_not_felt() {
        // Regression: the body's contact skips held nodes, so the first
        // touch must too (a press on the held base felt a force the body
        // never solved).
        let surface = vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(0.05, 0.0, 0.0)];
        let (mut scratch, mut patch) = (Vec::new(), Vec::new());
        gather_patch(&surface, &[false, true], Vec3::new(0.0, 0.0, 0.007), 0.06, &mut scratch, &mut patch);
        assert_eq!(patch, vec![surface[1]]);
        let mut local = touching(Mat3::zeros());
        local.touching = false;
        local.centre = None;
        local.patch = patch;
        assert_eq!(local_force(&local, Some(Vec3::new(0.0, 0.0, 0.007))), Vec3::zeros());
    }
}
