//! Helpers shared by the device kinds' `plan_primitive`: a motion target
//! kept inside the envelope, a motion slowed to a speed limit, each change
//! said in a note that the recording keeps.

use thera_engine::device::PlanNote;
use thera_engine::envelope::Envelope;

/// Clamp `value` into limit `limit` of `envelope` less `margin` on each
/// side. `what` names the argument, `channel` the limit, `unit` both.
pub fn clamp_target(
    envelope: &Envelope,
    limit: usize,
    margin: f64,
    value: &mut f64,
    (what, channel, unit): (&str, &str, &str),
    notes: &mut Vec<PlanNote>,
) {
    let (lo, hi) = envelope.limit(limit);
    let (a, b) = (lo + margin, hi - margin);
    let t = value.clamp(a.min(b), b.max(a));
    if t != *value {
        notes.push(PlanNote {
            what: format!(
                "move_to {what} {:.2} {unit} clamped to {t:.2} {unit} ({channel} envelope {lo} .. {hi} {unit}, {margin} {unit} margin)",
                *value
            ),
        });
        *value = t;
    }
}

/// Lengthen `duration` (s) so that covering `dist` never exceeds `vmax`;
/// `param` names the speed limit, `unit` its unit.
pub fn limit_speed(
    dist: f64,
    duration: &mut f64,
    vmax: f64,
    (param, unit): (&str, &str),
    notes: &mut Vec<PlanNote>,
) {
    if dist > 0.0 && dist / duration.max(1e-9) > vmax {
        let d = dist / vmax;
        notes.push(PlanNote {
            what: format!(
                "move_to slowed to {param} {vmax} {unit}: {d:.2} s instead of {:.2} s",
                *duration
            ),
        });
        *duration = d;
    }
}
