//! Joint angles from the upper-arm IMU.
//!
//! docs/src/paper.md section 2: with the forearm fixed at full extension, the wrist sits at
//! `l_a (cθ1 cθ2, sθ1 cθ2, −sθ2)` in the shoulder frame, so θ1 = atan2(y, x) and
//! θ2 = asin(−z / l_a) from the direction of the upper arm alone; `l_a` cancels.
//!
//! Two mappings:
//! - [`OrientationMapping`]: the arm's direction from the IMU's orientation. A calibration
//!   at the start of each trial, with the arm at known angles, fixes the rotation from the
//!   IMU's world frame (z up, from gravity) to the shoulder frame. Two vectors fix a
//!   rotation: the arm's direction, and the vertical (TRIAD).
//! - [`AxisMap`]: a joint angle from one Euler angle of the IMU, with a sign and an
//!   offset, for rigs whose IMU is mounted so that one axis follows one joint.

use nalgebra::{Matrix3, Rotation3, Unit, UnitQuaternion, Vector3};

/// The unit direction of the upper arm in the shoulder frame at joint angles θ.
pub fn direction(theta: [f64; 2]) -> Vector3<f64> {
    let (s1, c1) = theta[0].sin_cos();
    let (s2, c2) = theta[1].sin_cos();
    Vector3::new(c1 * c2, s1 * c2, -s2)
}

/// The joint angles of a direction in the shoulder frame (any length).
pub fn angles(d: &Vector3<f64>) -> [f64; 2] {
    let n = d.norm();
    [d.y.atan2(d.x), (-d.z / n).clamp(-1.0, 1.0).asin()]
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum KinematicsError {
    #[error("the upper arm is within {0:.3} rad of the vertical at calibration; TRIAD needs an angle between them")]
    Degenerate(f64),
}

/// How the upper-arm IMU sits on the arm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrientationMapping {
    /// The sensor axis that points along the upper arm, towards the elbow.
    pub arm_axis: Unit<Vector3<f64>>,
    /// "Up" in the shoulder frame. At θ = 0 the arm hangs along +x, so up is −x.
    pub up: Unit<Vector3<f64>>,
}

impl Default for OrientationMapping {
    fn default() -> Self {
        OrientationMapping { arm_axis: Vector3::x_axis(), up: -Vector3::x_axis() }
    }
}

/// The rotation from the IMU's world frame to the shoulder frame, from one calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calibration {
    mapping: OrientationMapping,
    world_to_shoulder: Rotation3<f64>,
}

/// An orthonormal triad from a primary and a secondary direction.
fn triad(primary: &Vector3<f64>, secondary: &Vector3<f64>) -> Option<Matrix3<f64>> {
    let t1 = primary.normalize();
    let cross = t1.cross(secondary);
    let t2 = cross.try_normalize(1e-9)?;
    Some(Matrix3::from_columns(&[t1, t2, t1.cross(&t2)]))
}

impl OrientationMapping {
    /// Calibrate with the IMU reading `imu` (sensor to world) while the arm is at `theta`.
    /// Refused when the arm is within 0.05 rad of the vertical, where the rotation about the
    /// vertical is ill-determined.
    pub fn calibrate(&self, imu: &UnitQuaternion<f64>, theta: [f64; 2]) -> Result<Calibration, KinematicsError> {
        let arm_world = imu * self.arm_axis.into_inner();
        let up_world = Vector3::z();
        let gap = arm_world.angle(&up_world).min(arm_world.angle(&-up_world));
        const MIN_GAP_RAD: f64 = 0.05;
        if gap < MIN_GAP_RAD {
            return Err(KinematicsError::Degenerate(gap));
        }
        let world = triad(&arm_world, &up_world).ok_or(KinematicsError::Degenerate(gap))?;
        let shoulder = triad(&direction(theta), &self.up).ok_or(KinematicsError::Degenerate(gap))?;
        let world_to_shoulder = Rotation3::from_matrix_unchecked(shoulder * world.transpose());
        Ok(Calibration { mapping: *self, world_to_shoulder })
    }
}

impl Calibration {
    /// Joint angles from an IMU reading.
    pub fn angles(&self, imu: &UnitQuaternion<f64>) -> [f64; 2] {
        angles(&(self.world_to_shoulder * (imu * self.mapping.arm_axis.into_inner())))
    }
}

/// Which Euler angle of the IMU drives a joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EulerAxis {
    Roll = 0,
    Pitch = 1,
    Yaw = 2,
}

/// `θ = sign · euler[axis] + offset_rad`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisMap {
    pub axis: EulerAxis,
    pub sign: f64,
    pub offset_rad: f64,
}

impl AxisMap {
    /// The joint angle from the IMU's (roll, pitch, yaw) in degrees, as frame 0x53 gives them.
    pub fn angle(&self, euler_deg: [f64; 3]) -> f64 {
        self.sign * euler_deg[self.axis as usize].to_radians() + self.offset_rad
    }

    /// The offset that makes the current reading read `theta` (a calibration at rest).
    pub fn calibrated(mut self, euler_deg: [f64; 3], theta: f64) -> AxisMap {
        self.offset_rad = theta - self.sign * euler_deg[self.axis as usize].to_radians();
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    #[test]
    fn inverse_of_the_forward_kinematics() {
        // docs/src/paper.md 9.3: q1 at θ2 = 0 has the wrist at (0.107, 0.090, 0) for l_a = 0.14.
        let p = direction([0.6981, 0.0]) * 0.14;
        assert_relative_eq!(p.x, 0.107, epsilon = 5e-4);
        assert_relative_eq!(p.y, 0.090, epsilon = 5e-4);
        let th = angles(&p);
        assert_relative_eq!(th[0], 0.6981, epsilon = 1e-12);
        assert_relative_eq!(th[1], 0.0, epsilon = 1e-12);
    }

    /// A rig: the IMU's world frame relates to the shoulder frame by some rotation that keeps
    /// "up" consistent; the sensor sits on the arm with some roll about the arm's axis.
    fn imu_reading(
        world_to_shoulder: &Rotation3<f64>,
        map: &OrientationMapping,
        theta: [f64; 2],
        roll: f64,
    ) -> UnitQuaternion<f64> {
        let arm_world = world_to_shoulder.inverse() * direction(theta);
        let align = UnitQuaternion::rotation_between(&map.arm_axis.into_inner(), &arm_world)
            .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI));
        align * UnitQuaternion::from_axis_angle(&map.arm_axis, roll)
    }

    /// Rotations of the IMU world into the shoulder frame that send world up (z) to
    /// shoulder up (−x): one such rotation, then any turn about the vertical.
    fn rig() -> impl Strategy<Value = Rotation3<f64>> {
        (-3.1..3.1f64).prop_map(|yaw| {
            let base = Rotation3::rotation_between(&Vector3::z(), &-Vector3::x()).unwrap();
            base * Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
        })
    }

    proptest! {
        /// Calibrated once at the trial's start pose, the mapping returns the true angles
        /// everywhere in the joint ranges, whatever the rig's heading and the sensor's roll.
        #[test]
        fn calibrated_orientation_recovers_the_joint_angles(
            w2s in rig(),
            roll in -3.0..3.0f64,
            th1 in 0.1745..1.3963f64,
            th2 in 0.1745..0.5585f64,
        ) {
            let map = OrientationMapping::default();
            let start = [0.2, 0.2];
            let cal = map.calibrate(&imu_reading(&w2s, &map, start, roll), start).unwrap();
            let got = cal.angles(&imu_reading(&w2s, &map, [th1, th2], roll + 0.3));
            prop_assert!((got[0] - th1).abs() < 1e-9 && (got[1] - th2).abs() < 1e-9, "{got:?} vs {th1}, {th2}");
        }
    }

    #[test]
    fn vertical_arm_cannot_calibrate() {
        let map = OrientationMapping::default();
        let straight_down = UnitQuaternion::rotation_between(&Vector3::x(), &-Vector3::z()).unwrap();
        assert!(matches!(map.calibrate(&straight_down, [0.0, 0.0]), Err(KinematicsError::Degenerate(_))));
    }

    #[test]
    fn axis_mapping_applies_sign_and_offset_and_calibrates() {
        let roll = AxisMap { axis: EulerAxis::Roll, sign: -1.0, offset_rad: 0.0 };
        let pitch = AxisMap { axis: EulerAxis::Pitch, sign: 1.0, offset_rad: 0.1 };
        assert_relative_eq!(roll.angle([-30.0, 10.0, 99.0]), 30f64.to_radians(), epsilon = 1e-12);
        assert_relative_eq!(pitch.angle([-30.0, 10.0, 99.0]), 10f64.to_radians() + 0.1, epsilon = 1e-12);
        for m in [roll, pitch] {
            assert_eq!(m.calibrated([5.0, -3.0, 0.0], 0.2).angle([5.0, -3.0, 0.0]), 0.2);
        }
    }
}
