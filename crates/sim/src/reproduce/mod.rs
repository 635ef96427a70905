//! The paper's Section V rerun: Fig. 2 (probability vs ρ), Fig. 4 (error distribution) and
//! Table II with Figs. 5–6 (CLAMP-LF over 200 trials), and a sweep of Table II over the
//! choices the paper does not state. Every output is a pure function of
//! the fixed seeds here: fixed iteration order, no timestamps, parallel work collected by
//! index, so `reproduce` rewrites `docs/results/` bit for bit.

mod backends;
mod fig2;
mod fig4;
mod hiprec;
mod plot;
mod stats;
mod sweep;
mod table2;

use std::path::{Path, PathBuf};

/// What to reproduce.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    Fig2,
    Fig4,
    Table2,
    /// Table II over the unstated choices, with bootstrap intervals (not part of `All`:
    /// minutes, not seconds).
    Sweep,
    /// Fig. 2, Fig. 4 and Table II.
    All,
}

/// Why a reproduction failed.
#[derive(Debug, thiserror::Error)]
pub enum ReproduceError {
    #[error("writing {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("writing CSV: {0}")]
    Csv(#[from] csv::Error),
    #[error("plotting: {0}")]
    Plot(String),
    #[error(transparent)]
    Sim(#[from] crate::SimError),
}

/// Runs `target`, writing into `out` (created if missing); returns the files written.
pub fn reproduce(target: Target, out: &Path, quick: bool) -> Result<Vec<PathBuf>, ReproduceError> {
    std::fs::create_dir_all(out).map_err(|source| ReproduceError::Io {
        path: out.into(),
        source,
    })?;
    let mut written = Vec::new();
    if matches!(target, Target::Fig2 | Target::All) {
        written.extend(fig2::run(out)?);
    }
    if matches!(target, Target::Fig4 | Target::All) {
        written.extend(fig4::run(out)?);
    }
    if matches!(target, Target::Table2 | Target::All) {
        let config = if quick {
            table2::Config::quick()
        } else {
            table2::Config::paper()
        };
        written.extend(table2::run(out, &config)?);
    }
    if target == Target::Sweep {
        let config = if quick {
            sweep::SweepConfig::quick()
        } else {
            sweep::SweepConfig::full()
        };
        written.extend(sweep::run(out, &config)?);
    }
    Ok(written)
}

/// Writes `text` to `path`.
pub(crate) fn write_text(path: &Path, text: &str) -> Result<PathBuf, ReproduceError> {
    std::fs::write(path, text).map_err(|source| ReproduceError::Io {
        path: path.into(),
        source,
    })?;
    Ok(path.into())
}

/// Writes a CSV with `header` and string rows.
pub(crate) fn write_csv(
    path: &Path,
    header: &[&str],
    rows: impl IntoIterator<Item = Vec<String>>,
) -> Result<PathBuf, ReproduceError> {
    let mut writer = csv::Writer::from_path(path)?;
    writer.write_record(header)?;
    for row in rows {
        writer.write_record(&row)?;
    }
    writer.flush().map_err(|source| ReproduceError::Io {
        path: path.into(),
        source,
    })?;
    Ok(path.into())
}

/// Runs `run` twice into fresh directories and asserts that it writes the same files with
/// the same bytes, none empty: a reproduction target is a pure function of its seeds.
#[cfg(test)]
pub(crate) fn assert_rewritten_bit_for_bit(
    tag: &str,
    run: impl Fn(&Path) -> Result<Vec<PathBuf>, ReproduceError>,
) {
    let dir = std::env::temp_dir().join(format!("clamp-{tag}-{}", std::process::id()));
    let (a, b) = (dir.join("a"), dir.join("b"));
    std::fs::create_dir_all(&a).unwrap();
    std::fs::create_dir_all(&b).unwrap();
    let files = run(&a).unwrap();
    run(&b).unwrap();
    for file in files {
        let name = file.file_name().unwrap();
        let (x, y) = (
            std::fs::read(&file).unwrap(),
            std::fs::read(b.join(name)).unwrap(),
        );
        assert!(!x.is_empty());
        assert_eq!(x, y, "{name:?} differs between runs");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
