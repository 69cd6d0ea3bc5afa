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

/// B-Pref's six scripted teachers, by the names configs, presets and label logs use. (Their
/// rules and parameters are `reed_teacher`'s.)
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TeacherKind {
    Oracle,
    Mistake,
    Noisy,
    Skip,
    Myopic,
    Equal,
}

impl TeacherKind {
    pub const ALL: [TeacherKind; 6] = [
        TeacherKind::Oracle,
        TeacherKind::Mistake,
        TeacherKind::Noisy,
        TeacherKind::Skip,
        TeacherKind::Myopic,
        TeacherKind::Equal,
    ];

    /// The name a config, a preset and a label's provenance spell it with.
    pub const fn name(self) -> &'static str {
        match self {
            TeacherKind::Oracle => "oracle",
            TeacherKind::Mistake => "mistake",
            TeacherKind::Noisy => "noisy",
            TeacherKind::Skip => "skip",
            TeacherKind::Myopic => "myopic",
            TeacherKind::Equal => "equal",
        }
    }
}

impl std::fmt::Display for TeacherKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown teacher '{0}' (known: oracle, mistake, noisy, skip, myopic, equal)")]
pub struct UnknownTeacher(pub String);

impl std::str::FromStr for TeacherKind {
    type Err = UnknownTeacher;
    fn from_str(s: &str) -> Result<Self, UnknownTeacher> {
        TeacherKind::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| UnknownTeacher(s.to_string()))
    }
}
