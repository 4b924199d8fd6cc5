//! The robot-side runner's watchdog: which faults make a robot hold its default pose, and
//! when the policy may act again.
//!
//! A fault is seen either before the action goes out (a non-finite observation, a
//! non-finite action or a failed forward pass, an observation older than the bound) or
//! after the robot's step returned (an error or a step slower than the link timeout: the
//! link is lost; a step longer than the deadline). Every task's action is a joint target
//! q* = q0 + scale * a, so the held action is a = 0: the default pose q0.
//!
//! The rule: a fault seen before sending replaces that step's action with the default
//! pose; a fault seen after the step holds the default pose from the next step on. The
//! hold ends once `recover_steps` steps in a row have passed without any fault: the step
//! after them acts with the policy again. A fault during the hold restarts the count, so a
//! policy that fails every other step never acts.

/// A fault the runner checks for on every control step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Fault {
    /// The observation was older than the bound when the action went out.
    StaleObservation,
    /// The step (observation to the robot's step returning) took longer than the deadline.
    MissedDeadline,
    /// An observation value is NaN or infinite.
    NonFiniteObservation,
    /// The policy gave a NaN or infinite action.
    NonFiniteAction,
    /// The policy's forward pass failed.
    PolicyError,
    /// The robot's step returned an error, or returned after more than the link timeout.
    LostLink,
}

impl Fault {
    /// Every fault, in the order of the counters.
    pub(crate) const ALL: [Fault; 6] = [
        Fault::StaleObservation,
        Fault::MissedDeadline,
        Fault::NonFiniteObservation,
        Fault::NonFiniteAction,
        Fault::PolicyError,
        Fault::LostLink,
    ];

    /// The fault's name in logs and JSON.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Fault::StaleObservation => "stale_observation",
            Fault::MissedDeadline => "missed_deadline",
            Fault::NonFiniteObservation => "non_finite_observation",
            Fault::NonFiniteAction => "non_finite_action",
            Fault::PolicyError => "policy_error",
            Fault::LostLink => "lost_link",
        }
    }

    fn bit(self) -> u8 {
        1 << (self as u8)
    }
}

/// The faults of one step, as a set.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct Faults(u8);

impl Faults {
    /// Adds a fault.
    pub(crate) fn insert(&mut self, fault: Fault) {
        self.0 |= fault.bit();
    }

    /// Whether the set holds `fault`.
    pub(crate) fn contains(self, fault: Fault) -> bool {
        self.0 & fault.bit() != 0
    }

    /// Whether the set is empty.
    pub(crate) fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// The faults in the set, in [`Fault::ALL`]'s order.
    pub(crate) fn iter(self) -> impl Iterator<Item = Fault> {
        Fault::ALL.into_iter().filter(move |f| self.contains(*f))
    }

    fn union(self, other: Faults) -> Faults {
        Faults(self.0 | other.0)
    }
}

/// What changed at a step, for the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Event {
    /// A fault not seen at the step before: the robot holds (or keeps holding) its default pose.
    Began(Fault),
    /// The policy acts again after this many held steps.
    Recovered {
        /// Steps held since the hold began.
        held_steps: u64,
    },
}

/// Step counts of each fault and of the hold, as the runner reports them.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub(crate) struct FaultCounts {
    /// Steps with each fault, in [`Fault::ALL`]'s order.
    pub(crate) steps: [u64; Fault::ALL.len()],
    /// Steps that sent the default pose instead of the policy's action.
    pub(crate) held_steps: u64,
    /// Holds that ended with the policy acting again.
    pub(crate) recoveries: u64,
}

impl FaultCounts {
    /// Steps with `fault`.
    pub(crate) fn of(&self, fault: Fault) -> u64 {
        self.steps[fault as usize]
    }

    /// The counts as a JSON object: one key per fault, then `held_steps`, `recoveries`.
    pub(crate) fn to_json(&self) -> serde_json::Value {
        let mut map = serde_json::Map::new();
        for f in Fault::ALL {
            map.insert(f.name().into(), self.of(f).into());
        }
        map.insert("held_steps".into(), self.held_steps.into());
        map.insert("recoveries".into(), self.recoveries.into());
        serde_json::Value::Object(map)
    }
}

/// The hold-and-recover state machine; one [`Watchdog::before_send`] and one
/// [`Watchdog::after_step`] per control step.
#[derive(Debug, Clone)]
pub(crate) struct Watchdog {
    recover_steps: u32,
    holding: bool,
    /// Fault-free steps in a row while holding.
    clean: u32,
    /// Steps held in the current hold.
    held_now: u64,
    /// The faults seen so far at this step (before sending).
    this_step: Faults,
    /// The faults of the step before (a fault that persists is logged once).
    last_step: Faults,
    /// Whether this step sends the default pose.
    held: bool,
    counts: FaultCounts,
}

impl Watchdog {
    /// A watchdog that lets the policy act again after `recover_steps` fault-free steps in
    /// a row (0: at the first step without a fault).
    pub(crate) fn new(recover_steps: u32) -> Self {
        Self {
            recover_steps,
            holding: false,
            clean: 0,
            held_now: 0,
            this_step: Faults::default(),
            last_step: Faults::default(),
            held: false,
            counts: FaultCounts::default(),
        }
    }

    /// Whether this step may send the policy's action, given the faults seen before
    /// sending; `false` means send the default pose. Pushes what changed onto `events`.
    pub(crate) fn before_send(&mut self, faults: Faults, events: &mut Vec<Event>) -> bool {
        self.this_step = faults;
        let act = if !faults.is_empty() {
            self.holding = true;
            self.clean = 0;
            false
        } else if self.holding && self.clean >= self.recover_steps {
            self.holding = false;
            self.counts.recoveries += 1;
            events.push(Event::Recovered { held_steps: self.held_now });
            self.held_now = 0;
            true
        } else {
            !self.holding
        };
        self.held = !act;
        act
    }

    /// Ends the step with the faults seen after the robot's step returned. Pushes what
    /// changed onto `events`.
    pub(crate) fn after_step(&mut self, faults: Faults, events: &mut Vec<Event>) {
        let all = self.this_step.union(faults);
        for f in all.iter() {
            self.counts.steps[f as usize] += 1;
            if !self.last_step.contains(f) {
                events.push(Event::Began(f));
            }
        }
        if self.held {
            self.counts.held_steps += 1;
            self.held_now += 1;
        }
        if !faults.is_empty() {
            self.holding = true;
            self.clean = 0;
        } else if self.holding && all.is_empty() {
            self.clean += 1;
        }
        self.last_step = all;
        self.this_step = Faults::default();
    }

    /// Whether the robot is holding its default pose now.
    #[cfg(test)]
    pub(crate) fn holding(&self) -> bool {
        self.holding
    }

    /// The counts so far.
    pub(crate) fn counts(&self) -> &FaultCounts {
        &self.counts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one(f: Fault) -> Faults {
        let mut s = Faults::default();
        s.insert(f);
        s
    }

    /// Runs steps with the given (before, after) faults; returns whether each acted.
    fn run(wd: &mut Watchdog, steps: &[(Faults, Faults)], events: &mut Vec<Event>) -> Vec<bool> {
        steps
            .iter()
            .map(|&(before, after)| {
                let act = wd.before_send(before, events);
                wd.after_step(after, events);
                act
            })
            .collect()
    }

    #[test]
    fn a_fault_before_sending_holds_that_step_and_the_next_recover_steps() {
        let mut wd = Watchdog::new(2);
        let none = Faults::default();
        let nan = one(Fault::NonFiniteAction);
        let mut events = Vec::new();
        let acted = run(&mut wd, &[(none, none), (nan, none), (none, none), (none, none), (none, none)], &mut events);
        assert_eq!(acted, [true, false, false, false, true]);
        assert_eq!(events, [Event::Began(Fault::NonFiniteAction), Event::Recovered { held_steps: 3 }]);
        assert_eq!((wd.counts().of(Fault::NonFiniteAction), wd.counts().held_steps, wd.counts().recoveries), (1, 3, 1));
    }

    #[test]
    fn a_fault_after_the_step_holds_from_the_next_step_and_a_new_fault_restarts_the_count() {
        let mut wd = Watchdog::new(2);
        let none = Faults::default();
        let lost = one(Fault::LostLink);
        let mut events = Vec::new();
        let steps = [(none, lost), (none, lost), (none, none), (none, lost), (none, none), (none, none), (none, none)];
        let acted = run(&mut wd, &steps, &mut events);
        assert_eq!(acted, [true, false, false, false, false, false, true]);
        // Two steps in a row with the same fault log it once; it began again after a clean step.
        assert_eq!(
            events,
            [Event::Began(Fault::LostLink), Event::Began(Fault::LostLink), Event::Recovered { held_steps: 5 }]
        );
        assert_eq!(wd.counts().of(Fault::LostLink), 3);
        assert!(!wd.holding());
    }

    #[test]
    fn zero_recover_steps_acts_at_the_first_clean_step_and_the_json_names_every_fault() {
        let mut wd = Watchdog::new(0);
        let mut events = Vec::new();
        let stale = one(Fault::StaleObservation);
        let acted = run(&mut wd, &[(stale, Faults::default()), (Faults::default(), Faults::default())], &mut events);
        assert_eq!(acted, [false, true]);
        let json = wd.counts().to_json();
        for f in Fault::ALL {
            assert!(json.get(f.name()).is_some(), "{json}");
        }
        assert_eq!((json["stale_observation"].as_u64(), json["held_steps"].as_u64()), (Some(1), Some(1)));
    }
}
