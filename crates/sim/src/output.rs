//! A run as CSV: one row per step, fixed column order, no timestamps (bit-for-bit
//! reproducible from the scenario's seed).

use std::io::Write;

use super::run::RunRecord;

/// Writes `record` as CSV: step, leader trace, plan summary, present links
/// (`a-b;…` by node id), then per robot its control, true and estimated position.
pub fn write_run_csv<W: Write>(record: &RunRecord, out: W) -> Result<(), csv::Error> {
    let robots = record.steps.first().map_or(0, |s| s.truth.len());
    let mut writer = csv::Writer::from_writer(out);
    let mut header = vec![
        "step".to_owned(),
        "leader_trace".into(),
        "covariance_positive_definite".into(),
        "expected_cost".into(),
        "tied_actions".into(),
        "links_present".into(),
    ];
    for id in &record.node_ids[..robots] {
        for column in ["ux", "uy", "true_x", "true_y", "est_x", "est_y"] {
            header.push(format!("{id}_{column}"));
        }
    }
    writer.write_record(&header)?;
    for step in &record.steps {
        let links: Vec<_> = step
            .links
            .iter()
            .map(|&(a, b)| format!("{}-{}", record.node_ids[a], record.node_ids[b]))
            .collect();
        let mut row = vec![
            step.step.to_string(),
            step.leader_trace.to_string(),
            step.covariance_positive_definite.to_string(),
            step.plan
                .as_ref()
                .map_or(String::new(), |p| p.expected_cost.to_string()),
            step.plan
                .as_ref()
                .map_or(String::new(), |p| p.tied_actions.to_string()),
            links.join(";"),
        ];
        for i in 0..robots {
            for v in [step.controls[i], step.truth[i], step.estimate[i]] {
                row.push(v.x.to_string());
                row.push(v.y.to_string());
            }
        }
        writer.write_record(&row)?;
    }
    writer.flush()?;
    Ok(())
}
