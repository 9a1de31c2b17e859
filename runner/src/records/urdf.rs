//! The robot an experiment drives as URDF, for `robot_state_publisher` and RViz: its one
//! writer. The joints are the experiment's, each revolute within its declared range, named as
//! on `/joint_states`, so that the arm moves from those messages alone.
//!
//! The paper's shoulder (docs/src/paper.md sections 1 and 2) is its kinematics: in the
//! shoulder frame, abad turns about z and then fe about the turned y, so that the arm points
//! along R_z(θ1) R_y(θ2) x̂ = (cθ1 cθ2, sθ1 cθ2, −sθ2), and the wrist is l_a = 0.14 m along it.
//! Any other robot is a chain: each joint about the z axis of the link before it, each link
//! [`LINK_M`] long along its x axis.

use std::fmt::Write as _;

use softtrack_api::JointSpec;

/// The paper's upper arm, shoulder to wrist with the forearm at full extension, m.
pub const UPPER_ARM_M: f64 = 0.14;

/// Each link of a robot whose geometry the experiment does not give, m: long enough to see a
/// joint turn it.
pub const LINK_M: f64 = 0.05;

/// A protocol whose cases drive different robots: one description holds one.
#[derive(Debug, thiserror::Error)]
#[error("{file}: case {other} declares other joints than case {first}: a URDF describes one robot")]
pub struct TwoRobots {
    file: String,
    first: String,
    other: String,
}

/// The URDF of the robot `plan`'s cases drive, which must be one.
pub fn of_plan(plan: &crate::experiment::config::Plan) -> Result<String, TwoRobots> {
    let first = &plan.cases[0];
    let names = |c: &crate::experiment::config::Case| c.robot.iter().map(|j| j.name.clone()).collect::<Vec<_>>();
    if let Some(other) = plan.cases.iter().find(|c| names(c) != names(first)) {
        return Err(TwoRobots {
            file: plan.source.display().to_string(),
            first: first.name.to_string(),
            other: other.name.to_string(),
        });
    }
    Ok(urdf(&plan.name, &first.robot))
}

/// The URDF of `robot` (every declared joint, in the file's order), named `name`.
pub fn urdf(name: &str, robot: &[JointSpec]) -> String {
    let mut out = String::new();
    let _ = writeln!(out, r#"<?xml version="1.0"?>"#);
    let _ = writeln!(
        out,
        "<!-- Made by softtrack {} from the experiment {name}. The actuators are pumps, not motors: the \
         effort and velocity limits URDF requires of a revolute joint stand for none. -->",
        env!("CARGO_PKG_VERSION")
    );
    let _ = writeln!(out, r#"<robot name="{}">"#, escape(name));
    if softtrack_api::is_shoulder(robot) {
        let _ = writeln!(out, r#"  <link name="torso"/>"#);
        let _ = writeln!(out, r#"  <link name="abad_link"/>"#);
        joint(&mut out, &robot[0], "torso", "abad_link", [0.0; 3], [0.0, 0.0, 1.0]);
        link(&mut out, "upper_arm", UPPER_ARM_M);
        joint(&mut out, &robot[1], "abad_link", "upper_arm", [0.0; 3], [0.0, 1.0, 0.0]);
        let _ = writeln!(out, r#"  <link name="wrist"/>"#);
        fixed(&mut out, "upper_arm", "wrist", UPPER_ARM_M);
    } else {
        let _ = writeln!(out, r#"  <link name="base_link"/>"#);
        let mut parent = "base_link".to_string();
        for (k, j) in robot.iter().enumerate() {
            let child = format!("{}_link", j.name);
            link(&mut out, &child, LINK_M);
            // The first joint sits at the base; each next one at the end of the link before.
            let along = if k == 0 { 0.0 } else { LINK_M };
            joint(&mut out, j, &parent, &child, [along, 0.0, 0.0], [0.0, 0.0, 1.0]);
            parent = child;
        }
        let _ = writeln!(out, r#"  <link name="tip"/>"#);
        fixed(&mut out, &parent, "tip", LINK_M);
    }
    let _ = writeln!(out, "</robot>");
    out
}

/// A link drawn as a thin cylinder `length_m` long along its x axis.
fn link(out: &mut String, name: &str, length_m: f64) {
    let half = length_m / 2.0;
    let _ = writeln!(out, r#"  <link name="{}">"#, escape(name));
    let _ = writeln!(out, "    <visual>");
    // A cylinder is along its z axis: a quarter turn about y lays it along x.
    let _ = writeln!(out, r#"      <origin xyz="{half} 0 0" rpy="0 {} 0"/>"#, std::f64::consts::FRAC_PI_2);
    let _ = writeln!(out, r#"      <geometry><cylinder radius="0.01" length="{length_m}"/></geometry>"#);
    let _ = writeln!(out, "    </visual>");
    let _ = writeln!(out, "  </link>");
}

fn joint(out: &mut String, j: &JointSpec, parent: &str, child: &str, xyz: [f64; 3], axis: [f64; 3]) {
    let _ = writeln!(out, r#"  <joint name="{}" type="revolute">"#, escape(&j.name));
    let _ = writeln!(out, r#"    <parent link="{}"/>"#, escape(parent));
    let _ = writeln!(out, r#"    <child link="{}"/>"#, escape(child));
    let _ = writeln!(out, r#"    <origin xyz="{} {} {}" rpy="0 0 0"/>"#, xyz[0], xyz[1], xyz[2]);
    let _ = writeln!(out, r#"    <axis xyz="{} {} {}"/>"#, axis[0], axis[1], axis[2]);
    let _ = writeln!(
        out,
        r#"    <limit lower="{}" upper="{}" effort="0" velocity="0"/>"#,
        j.model.min_rad, j.model.max_rad
    );
    let _ = writeln!(out, "  </joint>");
}

fn fixed(out: &mut String, parent: &str, child: &str, along_m: f64) {
    let _ = writeln!(out, r#"  <joint name="{}_fixed" type="fixed">"#, escape(child));
    let _ = writeln!(out, r#"    <parent link="{}"/>"#, escape(parent));
    let _ = writeln!(out, r#"    <child link="{}"/>"#, escape(child));
    let _ = writeln!(out, r#"    <origin xyz="{along_m} 0 0" rpy="0 0 0"/>"#);
    let _ = writeln!(out, "  </joint>");
}

/// Joint and experiment names are letters, digits, `-` and `_` (the loader checks), but a
/// writer of XML escapes what it writes.
fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}
