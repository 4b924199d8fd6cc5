//! Named layouts of the flat vectors a task exchanges: which index holds what, in which unit.
//!
//! Every vector on the wire (observation, action, privileged information, policy
//! observation, command) is a flat `[f32]`; its [`Layout`] names the fields in order, so
//! that a learner, an imaginer and a plot can find "joint_vel" without hard-coded indices.

/// One named slice of a flat vector.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Field {
    /// Field name, e.g. `joint_vel`.
    pub(crate) name: String,
    /// Index of the first element.
    pub(crate) offset: usize,
    /// Number of elements.
    pub(crate) size: usize,
    /// Unit of every element, e.g. `rad/s`; `1` for dimensionless values.
    pub(crate) unit: String,
}

impl Field {
    /// The indices this field occupies.
    #[cfg(test)]
    pub(crate) fn range(&self) -> std::ops::Range<usize> {
        self.offset..self.offset + self.size
    }
}

/// The fields of a flat vector, contiguous and in order.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Layout {
    /// Fields in index order; `fields[i + 1].offset == fields[i].offset + fields[i].size`.
    pub(crate) fields: Vec<Field>,
    /// Total number of elements (sum of the field sizes).
    pub dim: usize,
}

impl Layout {
    /// A layout from `(name, size, unit)` triples, laid out one after the other.
    pub(crate) fn new(fields: &[(&str, usize, &str)]) -> Self {
        let mut offset = 0;
        let fields = fields
            .iter()
            .map(|&(name, size, unit)| {
                let field = Field { name: name.to_string(), offset, size, unit: unit.to_string() };
                offset += size;
                field
            })
            .collect();
        Self { fields, dim: offset }
    }

    /// The fields' names and index ranges, in order (for plots and viewers).
    pub fn named(&self) -> impl Iterator<Item = (&str, std::ops::Range<usize>)> + '_ {
        self.fields.iter().map(|f| (f.name.as_str(), f.offset..f.offset + f.size))
    }

    /// A layout with no field (dimension 0).
    pub(crate) fn empty() -> Self {
        Self::default()
    }

    /// The field called `name`.
    #[cfg(test)]
    pub(crate) fn get(&self, name: &str) -> Option<&Field> {
        self.fields.iter().find(|f| f.name == name)
    }

    /// The fields of `parts`, one layout after the other, offsets shifted.
    pub(crate) fn concat(parts: &[&Layout]) -> Self {
        let mut triples = Vec::new();
        for part in parts {
            for f in &part.fields {
                triples.push((f.name.as_str(), f.size, f.unit.as_str()));
            }
        }
        Self::new(&triples)
    }

    /// True if the fields are contiguous from 0, uniquely named, and sum to `dim`.
    #[cfg(test)]
    pub(crate) fn is_consistent(&self) -> bool {
        let mut offset = 0;
        for (i, f) in self.fields.iter().enumerate() {
            if f.offset != offset || self.fields[..i].iter().any(|g| g.name == f.name) {
                return false;
            }
            offset += f.size;
        }
        offset == self.dim
    }
}

/// All vector layouts of a task.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TaskLayouts {
    /// World-model state o_t (what the world model predicts).
    pub observation: Layout,
    /// Action a_t (normalized to [-1, 1]).
    pub action: Layout,
    /// Privileged information c_t (predicted by the world model, not seen by the policy).
    pub privileged: Layout,
    /// Policy input: observation, command, last action.
    pub policy_observation: Layout,
    /// Task command (may be empty).
    pub command: Layout,
    /// Indices into the privileged vector that are contact flags (0 or 1), predicted as
    /// logits and thresholded at sigmoid > 0.5; the other privileged values are regression.
    pub contact_indices: Vec<usize>,
}

impl TaskLayouts {
    /// Builds the layouts; the policy observation is observation ++ command ++ last action.
    pub(crate) fn new(
        observation: Layout,
        action: Layout,
        privileged: Layout,
        command: Layout,
        contact_indices: Vec<usize>,
    ) -> Self {
        let last_action = Layout {
            fields: action.fields.iter().map(|f| Field { name: format!("last_{}", f.name), ..f.clone() }).collect(),
            dim: action.dim,
        };
        let policy_observation = Layout::concat(&[&observation, &command, &last_action]);
        Self { observation, action, privileged, policy_observation, command, contact_indices }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_accumulate_and_dims_sum() {
        let l = Layout::new(&[("a", 2, "m"), ("b", 3, "rad")]);
        assert_eq!(l.dim, 5);
        assert_eq!(l.get("b").map(Field::range), Some(2..5));
        assert!(l.get("c").is_none());
        assert!(l.is_consistent());
    }

    #[test]
    fn policy_observation_is_observation_command_last_action() {
        let t = TaskLayouts::new(
            Layout::new(&[("x", 2, "m")]),
            Layout::new(&[("u", 1, "1")]),
            Layout::empty(),
            Layout::new(&[("c", 3, "m/s")]),
            vec![],
        );
        let names: Vec<_> = t.policy_observation.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["x", "c", "last_u"]);
        assert_eq!(t.policy_observation.dim, 6);
    }
}
