//! What a recorded dataset holds, as one JSON object: the summary `rwm collect` prints
//! and `rwm eval dataset` prints for any folder of MCAP files.
//!
//! Transitions, episodes, falls (terminations) per ended episode and per minute of robot
//! time, the mean length of the episodes that ended, the episode lengths (median, 90th
//! percentile, longest) and how many episodes are long enough for a forecast window, the
//! mean forward (base-frame v_x) and planar speed when the observation has
//! `base_lin_vel`, and per foot, the fraction of steps in contact and the number of
//! touch-downs (also per second of robot time). A foot's contact is its `foot_contact` flag,
//! or for a robot that reports `foot_height` instead (g1), a height below 1 cm, the
//! threshold of g1's feet air time. For a velocity command (`command_lin_vel_xy`), the same
//! while the command asks for more than [`MOVING_COMMAND`] m/s, and how the steps
//! alternate then: the share of touch-downs whose foot is not the one that touched down
//! last in the episode (1 for a walk, 0.5 or less for a hop on one leg with the other
//! foot dabbing).
use std::collections::HashMap;

use rwm_protocol::log::Dataset;
use rwm_protocol::VectorLayout;

/// Foot height below which a foot counts as down (m), as g1's `foot_down_height`.
const FOOT_DOWN_HEIGHT: f32 = 0.01;

/// Planar command speed (m/s) above which a robot is asked to walk, not to stand.
const MOVING_COMMAND: f64 = 0.3;

/// Per episode: its rows, the last contact of each foot, and the foot that touched down last.
type EpisodeFeet = (u64, Vec<bool>, Option<usize>);

/// How each foot's contact is read from the privileged vector.
#[derive(Debug, Clone, Copy)]
enum FootSignal {
    /// `foot_contact` flags at this offset: > 0.5 is down.
    Flag(usize),
    /// `foot_height` in metres at this offset: below [`FOOT_DOWN_HEIGHT`] is down.
    Height(usize),
}

impl FootSignal {
    fn down(self, privileged: &[f32], foot: usize) -> bool {
        match self {
            FootSignal::Flag(at) => privileged[at + foot] > 0.5,
            FootSignal::Height(at) => privileged[at + foot] < FOOT_DOWN_HEIGHT,
        }
    }
}

fn field(layout: &Option<VectorLayout>, name: &str) -> Option<(usize, usize)> {
    layout.as_ref()?.fields.iter().find(|f| f.name == name).map(|f| (f.offset as usize, f.size as usize))
}

/// The value at quantile `q` of `sorted` (nearest rank); 0 when empty.
fn quantile(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// The summary of `data`; `seconds` is the wall time the collection took, if known, and
/// `window_steps` the episode length a forecast window needs (the suite's M + H).
pub(crate) fn summarize(data: &Dataset, seconds: Option<f64>, window_steps: u64) -> serde_json::Value {
    let Some(spec) = data.specs.values().next() else {
        return serde_json::json!({"transitions": data.transitions()});
    };
    let (o, c) = (spec.obs_dim(), spec.priv_dim());
    let lin_vel = field(&spec.observation, "base_lin_vel").map(|(at, _)| at);
    let feet = field(&spec.privileged, "foot_contact")
        .map(|(at, n)| (FootSignal::Flag(at), n))
        .or_else(|| field(&spec.privileged, "foot_height").map(|(at, n)| (FootSignal::Height(at), n)));
    let n_feet = feet.map_or(0, |(_, n)| n);
    let cmd_dim = spec.cmd_dim();
    let command_xy = field(&spec.command, "command_lin_vel_xy").filter(|&(_, n)| n >= 2).map(|(at, _)| at);
    let (mut moving_rows, mut moving_touch_downs) = (0u64, vec![0u64; n_feet]);
    // Touch-downs while moving after the episode's first, and those by another foot than the last.
    let (mut successive, mut alternating) = (0u64, 0u64);
    let (mut rows, mut terminated, mut ended, mut ended_steps) = (0u64, 0u64, 0u64, 0u64);
    let (mut vx_sum, mut vxy_sum) = (0f64, 0f64);
    let mut in_contact = vec![0u64; n_feet];
    let mut touch_downs = vec![0u64; n_feet];
    let mut episodes: HashMap<(&str, u32, u64), EpisodeFeet> = HashMap::new();
    for b in &data.batches {
        for i in 0..b.count as usize {
            rows += 1;
            terminated += b.terminated[i] as u64;
            if b.terminated[i] || b.truncated[i] {
                ended += 1;
                ended_steps += b.step[i] as u64 + 1;
            }
            // Rows, not the last step + 1: a dataset cut from a longer recording holds
            // only part of the episodes at its edges, and a window needs the rows.
            let (length, previous, last_foot) = episodes
                .entry((b.actor_id.as_str(), b.env[i], b.episode[i]))
                .or_insert_with(|| (0, vec![true; n_feet], None));
            *length += 1;
            let moving = command_xy.is_some_and(|at| {
                let c = &b.command[i * cmd_dim..(i + 1) * cmd_dim];
                f64::from(c[at]).hypot(f64::from(c[at + 1])) > MOVING_COMMAND
            });
            moving_rows += moving as u64;
            if let Some(v) = lin_vel {
                let (vx, vy) = (b.next_obs[i * o + v] as f64, b.next_obs[i * o + v + 1] as f64);
                vx_sum += vx;
                vxy_sum += vx.hypot(vy);
            }
            if let Some((signal, _)) = feet {
                let privileged = &b.next_privileged[i * c..(i + 1) * c];
                for f in 0..n_feet {
                    let down = signal.down(privileged, f);
                    in_contact[f] += down as u64;
                    let touch_down = down && !previous[f];
                    touch_downs[f] += touch_down as u64;
                    previous[f] = down;
                    if touch_down {
                        if moving {
                            moving_touch_downs[f] += 1;
                            if let Some(last) = *last_foot {
                                successive += 1;
                                alternating += (last != f) as u64;
                            }
                        }
                        *last_foot = Some(f);
                    }
                }
            }
        }
    }
    let mut sorted: Vec<u64> = episodes.values().map(|(length, _, _)| *length).collect();
    sorted.sort_unstable();
    let long_enough: Vec<u64> = sorted.iter().copied().filter(|&l| l >= window_steps).collect();
    let robot_minutes = rows as f64 * spec.dt / 60.0;
    let per_row = |sum: f64| lin_vel.map(|_| sum / rows.max(1) as f64);
    serde_json::json!({
        "robot": spec.robot,
        "task": spec.task,
        "transitions": rows,
        "files": data.files.len(),
        "seconds": seconds,
        "episodes": sorted.len(),
        "episodes_ended": ended,
        "falls": terminated,
        "falls_per_ended_episode": terminated as f64 / ended.max(1) as f64,
        "mean_ended_episode_steps": ended_steps as f64 / ended.max(1) as f64,
        "falls_per_robot_minute": terminated as f64 / robot_minutes.max(1e-9),
        "episode_steps_median": quantile(&sorted, 0.5),
        "episode_steps_p90": quantile(&sorted, 0.9),
        "episode_steps_max": sorted.last().copied().unwrap_or(0),
        "window_steps": window_steps,
        "episodes_of_window_steps_or_more": long_enough.len(),
        "transitions_in_those_episodes": long_enough.iter().sum::<u64>(),
        "mean_forward_speed_m_s": per_row(vx_sum),
        "mean_planar_speed_m_s": per_row(vxy_sum),
        "foot_contact_fraction": in_contact.iter().map(|&k| k as f64 / rows.max(1) as f64).collect::<Vec<_>>(),
        "foot_touch_downs_per_s": touch_downs.iter().map(|&k| k as f64 / (rows as f64 * spec.dt).max(1e-9)).collect::<Vec<_>>(),
        "foot_touch_downs": touch_downs,
        "moving_command_m_s": command_xy.map(|_| MOVING_COMMAND),
        "moving_transitions": command_xy.map(|_| moving_rows),
        "moving_foot_touch_downs_per_s": command_xy.map(|_| {
            moving_touch_downs.iter().map(|&k| k as f64 / (moving_rows as f64 * spec.dt).max(1e-9)).collect::<Vec<_>>()
        }),
        "moving_alternating_touch_down_share": (command_xy.is_some() && successive > 0).then(|| alternating as f64 / successive as f64),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rwm_protocol::{TransitionBatch, VectorField};

    fn layout(fields: &[(&str, u32, u32)]) -> Option<VectorLayout> {
        Some(VectorLayout {
            fields: fields
                .iter()
                .map(|&(name, offset, size)| VectorField { name: name.into(), offset, size, ..Default::default() })
                .collect(),
            dim: fields.iter().map(|f| f.2).sum(),
        })
    }

    /// One env, two episodes: 4 steps ending in a fall, then 2 steps (the second cut from
    /// a longer recording: its steps start at 7); one foot whose
    /// height goes 0, 0.05, 0, 0 | 0.05, 0 (two touch-downs after lift-offs).
    fn dataset() -> Dataset {
        let spec = rwm_protocol::RobotSpec {
            actor_id: "a".into(),
            robot: "r".into(),
            task: "t".into(),
            dt: 0.02,
            observation: layout(&[("base_lin_vel", 0, 3)]),
            privileged: layout(&[("foot_height", 0, 1)]),
            ..Default::default()
        };
        let heights = [0.0, 0.05, 0.0, 0.0, 0.05, 0.0];
        let batch = TransitionBatch {
            actor_id: "a".into(),
            count: 6,
            env: vec![0; 6],
            episode: vec![0, 0, 0, 0, 1, 1],
            step: vec![0, 1, 2, 3, 7, 8],
            next_obs: (0..6).flat_map(|_| [0.3, 0.4, 0.0]).collect(),
            next_privileged: heights.to_vec(),
            terminated: vec![false, false, false, true, false, false],
            truncated: vec![false; 6],
            ..Default::default()
        };
        let mut data = Dataset::default();
        data.specs.insert("a".into(), spec);
        data.batches.push(batch);
        data
    }

    #[test]
    fn counts_episodes_falls_speed_and_foot_heights() {
        let s = summarize(&dataset(), None, 3);
        assert_eq!(s["transitions"], 6);
        assert_eq!(s["episodes"], 2);
        assert_eq!(s["falls"], 1);
        assert_eq!(s["episode_steps_max"], 4);
        assert_eq!(s["episodes_of_window_steps_or_more"], 1);
        assert_eq!(s["transitions_in_those_episodes"], 4);
        assert!((s["mean_forward_speed_m_s"].as_f64().unwrap() - 0.3).abs() < 1e-6);
        assert!((s["mean_planar_speed_m_s"].as_f64().unwrap() - 0.5).abs() < 1e-6);
        assert!((s["foot_contact_fraction"][0].as_f64().unwrap() - 4.0 / 6.0).abs() < 1e-9);
        assert_eq!(s["foot_touch_downs"][0], 2);
    }

    /// Two feet, one episode, the command moving (0.5 m/s) but for the last two rows:
    /// left down, right down, left down, left down again (a hop), then, standing, right.
    #[test]
    fn touch_downs_per_second_and_how_they_alternate_while_moving() {
        let spec = rwm_protocol::RobotSpec {
            actor_id: "a".into(),
            robot: "r".into(),
            task: "t".into(),
            dt: 0.5,
            privileged: layout(&[("foot_height", 0, 2)]),
            command: layout(&[("command_lin_vel_xy", 0, 2), ("command_ang_vel_z", 2, 1)]),
            ..Default::default()
        };
        // (left, right) heights per row; both start down, so the first row lifts them.
        let up = 0.05;
        let heights = [(up, up), (0.0, up), (0.0, 0.0), (up, 0.0), (0.0, up), (up, up), (0.0, up), (up, up), (up, 0.0)];
        let n = heights.len();
        let moving = n - 2;
        let batch = TransitionBatch {
            actor_id: "a".into(),
            count: n as u32,
            env: vec![0; n],
            episode: vec![0; n],
            step: (0..n as u32).collect(),
            next_privileged: heights.iter().flat_map(|&(l, r)| [l, r]).collect(),
            command: (0..n).flat_map(|i| if i < moving { [0.3, 0.4, 0.0] } else { [0.0, 0.1, 0.5] }).collect(),
            terminated: vec![false; n],
            truncated: vec![false; n],
            ..Default::default()
        };
        let mut data = Dataset::default();
        data.specs.insert("a".into(), spec);
        data.batches.push(batch);
        let s = summarize(&data, None, 1);
        assert_eq!(s["foot_touch_downs"], serde_json::json!([3, 2]));
        assert_eq!(s["foot_touch_downs_per_s"], serde_json::json!([3.0 / 4.5, 2.0 / 4.5]));
        assert_eq!(s["moving_transitions"], moving);
        // While moving: left at rows 1, 4, 6 and right at row 2: L R L L.
        assert_eq!(s["moving_foot_touch_downs_per_s"], serde_json::json!([3.0 / 3.5, 1.0 / 3.5]));
        let share = s["moving_alternating_touch_down_share"].as_f64().unwrap();
        assert!((share - 2.0 / 3.0).abs() < 1e-12, "R after L, L after R, then L after L: {share}");
    }
}
