//! `[arm_override.<arm>]`: the deep merge of an arm's partial scenario into the file.

use super::{ArmName, Scenario, ScenarioError};

/// Deep merge of an override into a scenario table: tables merge key by key, recursively; an
/// array of tables that all have a string `name` (`[[phase]]`, `[[contact.obstacle]]`) merges
/// element by element on `name` (a new name is appended); anything else (values, other arrays,
/// an empty override array) replaces.
pub fn merge_override(base: &mut toml::Value, over: toml::Value) {
    fn name_of(v: &toml::Value) -> Option<&str> {
        v.as_table()?.get("name")?.as_str()
    }
    fn named(a: &[toml::Value]) -> bool {
        a.iter().all(|v| name_of(v).is_some())
    }
    match (base, over) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(bv) => merge_override(bv, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (toml::Value::Array(b), toml::Value::Array(o))
            if !o.is_empty() && named(b) && named(&o) =>
        {
            for item in o {
                let name = name_of(&item).unwrap_or_default().to_string();
                match b.iter_mut().find(|x| name_of(x) == Some(name.as_str())) {
                    Some(bi) => merge_override(bi, item),
                    None => b.push(item),
                }
            }
        }
        (b, o) => *b = o,
    }
}

impl Scenario {
    /// The file's table with `arm` selected and its override merged in, deserialised.
    pub(super) fn merged(
        table: &toml::Table,
        overrides: &toml::Table,
        arm: ArmName,
    ) -> Result<Self, ScenarioError> {
        let mut v = toml::Value::Table(table.clone());
        if let Some(o) = overrides.get(arm.as_str()) {
            merge_override(&mut v, o.clone());
        }
        if let toml::Value::Table(t) = &mut v {
            t.insert("arm".into(), toml::Value::String(arm.as_str().into()));
        }
        v.try_into().map_err(|e| ScenarioError::Parse {
            path: format!("<text> [arm_override.{}]", arm.as_str()),
            source: Box::new(e),
        })
    }
}
