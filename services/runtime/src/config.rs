//! The full effective configuration as the launcher wrote it (one TOML file
//! with the sections `[study]`, `[world]`, `[sensing]`, `[channel]`,
//! `[fusion]`, `[eval]`); each stage deserialises the sections it needs
//! with its own crate's config type and ignores the others.

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use serde::de::DeserializeOwned;

/// The parsed configuration file.
#[derive(Debug, Clone)]
pub struct FullConfig {
    table: toml::Table,
}

impl FullConfig {
    /// Reads and parses `path`.
    pub fn read(path: &Path) -> Result<FullConfig> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading config {}", path.display()))?;
        Self::parse(&text).with_context(|| format!("in config {}", path.display()))
    }

    /// Parses TOML text.
    pub fn parse(text: &str) -> Result<FullConfig> {
        let table: toml::Table = toml::from_str(text).context("parsing TOML")?;
        Ok(FullConfig { table })
    }

    /// Section `name` as `T` (missing section: `T`'s defaults through an
    /// empty table).
    pub fn section<T: DeserializeOwned>(&self, name: &str) -> Result<T> {
        let v = self
            .table
            .get(name)
            .cloned()
            .unwrap_or(toml::Value::Table(toml::Table::new()));
        v.try_into()
            .map_err(|e| anyhow!("config section [{name}]: {e}"))
    }

    /// A value by dotted path (`study.seed`), if present.
    pub fn get(&self, path: &str) -> Option<&toml::Value> {
        let mut parts = path.split('.');
        let mut v = self.table.get(parts.next()?)?;
        for p in parts {
            v = v.as_table()?.get(p)?;
        }
        Some(v)
    }

    /// An integer by path.
    pub fn u64(&self, path: &str) -> Result<u64> {
        match self.get(path) {
            Some(toml::Value::Integer(i)) if *i >= 0 => Ok(*i as u64),
            // TOML integers stop at 2^63 - 1; larger u64 values (seeds) are
            // written as decimal strings (launcher `config::u64_seed`).
            Some(toml::Value::String(t)) if t.parse::<u64>().is_ok() => Ok(t.parse::<u64>()?),
            Some(v) => bail!("config key `{path}` = {v}: expected an integer 0..=2^64-1"),
            None => bail!("config key `{path}` missing"),
        }
    }

    /// A number by path (integers accepted).
    pub fn f64(&self, path: &str) -> Result<f64> {
        match self.get(path) {
            Some(toml::Value::Float(f)) => Ok(*f),
            Some(toml::Value::Integer(i)) => Ok(*i as f64),
            Some(v) => bail!("config key `{path}` = {v}: expected a number"),
            None => bail!("config key `{path}` missing"),
        }
    }

    /// A string by path.
    pub fn str(&self, path: &str) -> Result<&str> {
        match self.get(path) {
            Some(toml::Value::String(s)) => Ok(s),
            Some(v) => bail!("config key `{path}` = {v}: expected a string"),
            None => bail!("config key `{path}` missing"),
        }
    }

    /// The run seed (`study.seed`, used directly as the run seed).
    pub fn seed(&self) -> Result<u64> {
        self.u64("study.seed")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sections_and_paths() {
        let c =
            FullConfig::parse("[study]\nseed = 7\n[world]\nrecord_s = 2.5\nx = \"a\"\n").unwrap();
        assert_eq!(c.seed().unwrap(), 7);
        assert_eq!(c.f64("world.record_s").unwrap(), 2.5);
        assert_eq!(c.str("world.x").unwrap(), "a");
        assert!(c.u64("world.x").is_err());
        assert!(c.u64("nope.seed").is_err());
        #[derive(serde::Deserialize, Default)]
        #[serde(default)]
        struct S {
            seed: u64,
        }
        assert_eq!(c.section::<S>("study").unwrap().seed, 7);
        assert_eq!(c.section::<S>("absent").unwrap().seed, 0);
    }
}
