//! What a sweep could and could not tell: per joint whether its torque scale κ was fitted or
//! held, and the one thing no free-motion sweep can tell, the arm's global torque scale.

use super::JointCalibration;

/// Why the sweep alone cannot pin a global torque scale: scaling every joint's κ, its
/// friction and the links' weights in water by the same factor predicts the same currents in
/// free motion, since nothing in free motion pushes on the arm with a known force. The priors
/// on the arm file's link weights keep the fit from handing the scale to them, but only a
/// known force can pin it.
pub const GLOBAL_SCALE_NOTE: &str = "a global torque scale (every joint's torque constant with \
    the friction and the link weights) cannot be told from a free-motion sweep: the fit keeps \
    it near the arm file's torque constants and efficiency by its priors; only a known force \
    (a known mass held, the tool pressed on a scale, the wrist sensor) pins it";

/// One line per joint (`names` in model order) of what the sweep told, then
/// [`GLOBAL_SCALE_NOTE`].
pub fn identifiability(fit: &[JointCalibration], names: &[String]) -> Vec<String> {
    let mut lines: Vec<String> = fit
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let name = names.get(i).map_or("?", String::as_str);
            match (c.identified, c.reason) {
                (false, why) => format!(
                    "{name}: not identified ({}): the arm file's values kept",
                    why.unwrap_or("no reason given")
                ),
                (true, Some(why)) => format!(
                    "{name}: friction fitted, torque scale held at 1 ({why})"
                ),
                (true, None) => format!(
                    "{name}: torque scale {:.3} ± {:.3} relative to the others' and friction fitted",
                    c.torque_scale, c.std[0]
                ),
            }
        })
        .collect();
    lines.push(format!("not identifiable: {GLOBAL_SCALE_NOTE}"));
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    fn joint(identified: bool, reason: Option<&'static str>) -> JointCalibration {
        JointCalibration {
            torque_scale: 1.05,
            coulomb_nm: 6.0,
            viscous_nm_s_per_rad: 20.0,
            std: [0.02, 0.1, 0.5],
            mass_scale: 1.0,
            volume_scale: 1.0,
            link_std: [0.0; 2],
            windows: 12,
            rms_before_nm: 1.0,
            rms_after_nm: 0.2,
            identified,
            reason,
        }
    }

    /// Each joint says what was fitted or held and why, and the global scale is always said
    /// to be out of the sweep's reach.
    #[test]
    fn the_report_says_what_the_sweep_could_and_could_not_tell() {
        let fit = [
            joint(true, None),
            joint(true, Some("its axis stays vertical")),
            joint(false, Some("too few windows")),
        ];
        let names: Vec<String> = ["G", "F", "E"].iter().map(|s| s.to_string()).collect();
        let lines = identifiability(&fit, &names);
        assert_eq!(lines.len(), 4);
        assert!(
            lines[0].starts_with("G: torque scale 1.050 ± 0.020"),
            "{}",
            lines[0]
        );
        assert!(
            lines[1].contains("held at 1 (its axis stays vertical)"),
            "{}",
            lines[1]
        );
        assert!(
            lines[2].contains("not identified (too few windows)"),
            "{}",
            lines[2]
        );
        assert!(
            lines[3].starts_with("not identifiable: a global torque scale"),
            "{}",
            lines[3]
        );
    }
}
