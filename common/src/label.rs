use serde::{Deserialize, Serialize};

/// A teacher's answer about one segment pair (σ1, σ2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Label {
    /// σ1 ≻ σ2 (B-Pref's label 0).
    PreferFirst,
    /// σ2 ≻ σ1 (B-Pref's label 1).
    PreferSecond,
    /// Equally preferable: trained with the soft target 0.5 / 0.5.
    Equal,
    /// The teacher declined to answer: the pair is dropped.
    Skip,
}

impl Label {
    /// The Bradley–Terry target P[σ2 ≻ σ1], or `None` for a skipped pair.
    pub fn target(self) -> Option<f64> {
        match self {
            Label::PreferFirst => Some(0.0),
            Label::PreferSecond => Some(1.0),
            Label::Equal => Some(0.5),
            Label::Skip => None,
        }
    }

    /// `PreferFirst` ↔ `PreferSecond`; `Equal` and `Skip` stay.
    pub fn flipped(self) -> Label {
        match self {
            Label::PreferFirst => Label::PreferSecond,
            Label::PreferSecond => Label::PreferFirst,
            other => other,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Label;

    #[test]
    fn targets_are_p_second_preferred() {
        assert_eq!(Label::PreferFirst.target(), Some(0.0));
        assert_eq!(Label::PreferSecond.target(), Some(1.0));
        assert_eq!(Label::Equal.target(), Some(0.5));
        assert_eq!(Label::Skip.target(), None);
        assert_eq!(Label::PreferFirst.flipped(), Label::PreferSecond);
        assert_eq!(Label::Equal.flipped(), Label::Equal);
    }
}
