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
use wayguard_sim::{Action, Pose};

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

/// Summarises an audit log; a line that is not an audit record is an error naming it.
pub fn explain(log: impl BufRead, top: usize) -> Result<Explanation, ShieldError> {
    let mut decisions = 0usize;
    let mut interventions = 0usize;
    let mut active = 0usize;
    let mut evade = 0usize;
    let mut episodes = std::collections::BTreeSet::new();
    let mut by_stage: BTreeMap<usize, usize> = BTreeMap::new();
    let mut by_action = [(0usize, 0usize); 4];
    let mut reasons: BTreeMap<String, usize> = BTreeMap::new();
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
    }
    let n = decisions.max(1) as f64;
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
    fn a_bad_line_is_named() {
        let e = explain("{\"not\": 1}\n".as_bytes(), 5).unwrap_err();
        assert!(e.to_string().contains("line 1"), "{e}");
        let empty = explain("".as_bytes(), 5).unwrap();
        assert_eq!(empty.decisions, 0);
    }
}
