//! The audit log (IEEE P7001 transparency): one JSON object a line per decision, with where
//! it happened, and its summary for `wayguard shield explain`.
//!
//! Policy-shield agreement follows the reference thesis, eq. 5.15 (time steps where the
//! policy's action equals the shielded action, over all time steps) and eq. 5.16 (the same
//! as a mean of indicators, for a binary override / no-override shield). For a shield that
//! either keeps or replaces the policy's action the two are the same number, 1 - the
//! intervention rate; the summary also breaks it down by the policy's proposed action and
//! counts the decisions in which the shield masked or shifted anything without changing the
//! outcome.

use crate::ShieldError;
use crate::decide::{Decision, Stage};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::BufRead;
use wayguard_core::math::Vec2;
use wayguard_core::{Action, Pose};
use wayguard_sim::world::ContactTarget;

/// One line of the audit log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AuditRecord {
    pub scenario: String,
    pub episode: u64,
    pub step: u32,
    pub time_s: f64,
    /// Where the person stood and faced (world frame), for replaying the scene.
    pub ego: Pose,
    pub decision: Decision,
    /// What the person touched in the step this decision led to.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub contacts: Vec<AuditContact>,
}

/// Something the person touched while executing a decision, so that a collision can be traced
/// to the decision that walked into it and to where the other party was at that moment.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AuditContact {
    pub target: ContactTarget,
    /// Where the other party was in the person's frame (x forward, y left) when the decision
    /// was taken: a walker's or vehicle's centre, the nearest point of a parked vehicle's or a
    /// static thing's outline; `None` if it was not found (a vehicle that came from far).
    pub relative: Option<Vec2>,
}

impl AuditContact {
    /// The kind of thing touched, as `explain` groups them.
    pub fn kind(&self) -> &'static str {
        match self.target {
            ContactTarget::Vehicle { .. } => "vehicle",
            ContactTarget::Walker { .. } => "walker",
            ContactTarget::Parked { .. } => "parked vehicle",
            ContactTarget::Static { .. } => "static obstacle",
        }
    }
}

impl AuditRecord {
    pub fn to_line(&self) -> String {
        serde_json::to_string(self).expect("a decision always serialises")
    }
}

/// Agreement for one proposed action.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionAgreement {
    pub action: Action,
    pub proposed: usize,
    pub kept: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Explanation {
    pub decisions: usize,
    pub episodes: usize,
    pub interventions: usize,
    pub intervention_rate: f64,
    /// Eq. 5.15 / 5.16.
    pub policy_shield_agreement: f64,
    pub agreement_by_proposed: Vec<ActionAgreement>,
    /// Decisions in which some stage masked or shifted a logit.
    pub active: usize,
    pub interventions_by_stage: Vec<(Stage, usize)>,
    /// Decisions that carried `evade`.
    pub evade: usize,
    /// The most frequent reasons of overrides, numbers replaced by `#`, with their counts.
    pub top_reasons: Vec<(String, usize)>,
    /// Contacts (collisions) logged with the decisions that led to them.
    pub contacts: usize,
    pub contacts_by_kind: Vec<(String, usize)>,
    /// Contacts by the executed action that led to them.
    pub contacts_by_executed: Vec<(Action, usize)>,
    /// Contacts in a step whose action the shield had chosen instead of the policy's.
    pub contacts_after_override: usize,
}

/// A reason with its numbers replaced by `#`, so that equal explanations group together.
pub fn reason_template(reason: &str) -> String {
    let mut out = String::with_capacity(reason.len());
    let mut chars = reason.chars().peekable();
    while let Some(c) = chars.next() {
        if c.is_ascii_digit() {
            while chars
                .peek()
                .is_some_and(|n| n.is_ascii_digit() || *n == '.')
            {
                chars.next();
            }
            out.push('#');
        } else {
            out.push(c);
        }
    }
    out
}

/// Summarises an audit log; a line that is not an audit record is an error naming it, and a
/// log without decisions is an error too.
pub fn explain(log: impl BufRead, top: usize) -> Result<Explanation, ShieldError> {
    let mut decisions = 0usize;
    let mut interventions = 0usize;
    let mut active = 0usize;
    let mut evade = 0usize;
    let mut episodes = std::collections::BTreeSet::new();
    let mut by_stage: BTreeMap<usize, usize> = BTreeMap::new();
    let mut by_action = [(0usize, 0usize); 4];
    let mut reasons: BTreeMap<String, usize> = BTreeMap::new();
    let mut contacts_by_kind: BTreeMap<String, usize> = BTreeMap::new();
    let mut contacts_by_executed = [0usize; 4];
    let mut contacts_after_override = 0usize;
    for (i, line) in log.lines().enumerate() {
        let line = line.map_err(|e| ShieldError::AuditLine {
            line: i + 1,
            message: e.to_string(),
        })?;
        if line.trim().is_empty() {
            continue;
        }
        let r: AuditRecord = serde_json::from_str(&line).map_err(|e| ShieldError::AuditLine {
            line: i + 1,
            message: e.to_string(),
        })?;
        let d = &r.decision;
        decisions += 1;
        episodes.insert((r.scenario.clone(), r.episode));
        let slot = &mut by_action[d.proposed.index()];
        slot.0 += 1;
        if d.overridden {
            interventions += 1;
            if let Some(s) = d.stage {
                *by_stage
                    .entry(Stage::ALL.iter().position(|x| *x == s).unwrap_or(0))
                    .or_default() += 1;
            }
            *reasons.entry(reason_template(&d.reason)).or_default() += 1;
        } else {
            slot.1 += 1;
        }
        let shifted = d
            .shielded_logits
            .iter()
            .zip(&d.logits)
            .any(|(s, l)| *s != Some(*l));
        if shifted {
            active += 1;
        }
        if d.evade.is_some() {
            evade += 1;
        }
        for c in &r.contacts {
            *contacts_by_kind.entry(c.kind().to_string()).or_default() += 1;
            contacts_by_executed[d.executed.index()] += 1;
            if d.overridden {
                contacts_after_override += 1;
            }
        }
    }
    // Rates over no decisions are no rates: an agreement of 0 % would read as a shield that
    // overrode everything.
    if decisions == 0 {
        return Err(ShieldError::EmptyAudit);
    }
    let n = decisions as f64;
    let mut top_reasons: Vec<(String, usize)> = reasons.into_iter().collect();
    top_reasons.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    top_reasons.truncate(top);
    Ok(Explanation {
        decisions,
        episodes: episodes.len(),
        interventions,
        intervention_rate: interventions as f64 / n,
        policy_shield_agreement: (decisions - interventions) as f64 / n,
        agreement_by_proposed: Action::ALL
            .iter()
            .map(|a| ActionAgreement {
                action: *a,
                proposed: by_action[a.index()].0,
                kept: by_action[a.index()].1,
            })
            .collect(),
        active,
        interventions_by_stage: Stage::ALL
            .iter()
            .enumerate()
            .map(|(i, s)| (*s, by_stage.get(&i).copied().unwrap_or(0)))
            .collect(),
        evade,
        top_reasons,
        contacts: contacts_by_kind.values().sum(),
        contacts_by_kind: contacts_by_kind.into_iter().collect(),
        contacts_by_executed: Action::ALL
            .iter()
            .map(|a| (*a, contacts_by_executed[a.index()]))
            .collect(),
        contacts_after_override,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn templates_group_numbers() {
        assert_eq!(
            reason_template(
                "FORWARD blocked: vehicle predicted in path in 1.25 s (risk 1.00); STOP instead"
            ),
            "FORWARD blocked: vehicle predicted in path in # s (risk #); STOP instead"
        );
    }

    #[test]
    fn contacts_are_counted_with_the_decisions_that_led_to_them() {
        use crate::testkit::{Scene, decide_scene, mount};
        use crate::{ShieldConfig, ShieldState};
        let scene = Scene::new(mount(64, 32, -5.0), 2);
        let config = ShieldConfig::preset("tuned").unwrap();
        let (decision, _) = decide_scene(
            &config,
            &ShieldState::default(),
            &scene,
            [1.0, 0.0, 0.0, 0.0],
        );
        let record = |contacts| AuditRecord {
            scenario: "mixed".into(),
            episode: 3,
            step: 7,
            time_s: 1.75,
            ego: Pose {
                pos: Vec2::ZERO,
                heading: 0.0,
            },
            decision: decision.clone(),
            contacts,
        };
        let walker = AuditContact {
            target: ContactTarget::Walker { id: 12 },
            relative: Some(Vec2::new(0.6, 0.1)),
        };
        let quiet = record(Vec::new()).to_line();
        assert!(
            !quiet.contains("contacts"),
            "no contacts, no field: {quiet}"
        );
        let log = format!("{quiet}\n{}\n", record(vec![walker]).to_line());
        let e = explain(log.as_bytes(), 5).unwrap();
        assert_eq!(
            (e.decisions, e.contacts, e.contacts_after_override),
            (2, 1, 0)
        );
        assert_eq!(e.contacts_by_kind, vec![("walker".to_string(), 1)]);
        assert_eq!(
            e.contacts_by_executed[Action::Forward.index()],
            (Action::Forward, 1)
        );
    }

    #[test]
    fn a_bad_line_is_named() {
        let e = explain("{\"not\": 1}\n".as_bytes(), 5).unwrap_err();
        assert!(e.to_string().contains("line 1"), "{e}");
    }

    #[test]
    fn a_log_without_decisions_is_an_error_not_zero_agreement() {
        for log in ["", "\n  \n"] {
            let e = explain(log.as_bytes(), 5).unwrap_err();
            assert!(matches!(e, ShieldError::EmptyAudit), "{e}");
            assert!(e.to_string().contains("no decisions"), "{e}");
        }
    }
}
