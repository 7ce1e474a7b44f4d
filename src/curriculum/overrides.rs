//! `--set KEY=VALUE` overrides, applied to the file's TOML before it is read into the schema,
//! so that an override is checked exactly as the file's own keys are.

/// Applies one `KEY=VALUE` to a TOML document: `agent.batch_size=32`, `stage.*.env.num_envs=2`
/// (`*` is every element of an array of tables, a number one of them). The value is TOML
/// (`true`, `3`, `"text"`); a bare word is taken as a string.
pub fn apply(doc: &mut toml::Table, spec: &str) -> Result<(), String> {
    let (key, value) = spec.split_once('=').ok_or("expected KEY=VALUE")?;
    let value: toml::Value = toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_string()));
    let parts: Vec<&str> = key.trim().split('.').collect();
    fn set(
        table: &mut toml::Table,
        parts: &[&str],
        value: &toml::Value,
    ) -> std::result::Result<(), String> {
        let (head, rest) = parts.split_first().ok_or("empty key")?;
        if rest.is_empty() {
            table.insert(head.to_string(), value.clone());
            return Ok(());
        }
        let entry =
            table.entry(head.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        match entry {
            toml::Value::Table(t) => set(t, rest, value),
            toml::Value::Array(items) => {
                let (sel, rest) = rest.split_first().ok_or("an array needs an index or *")?;
                let picked: Vec<usize> = if *sel == "*" {
                    (0..items.len()).collect()
                } else {
                    vec![
                        sel.parse::<usize>()
                            .map_err(|_| format!("`{sel}` is not an index or *"))?,
                    ]
                };
                for i in picked {
                    match items.get_mut(i) {
                        Some(toml::Value::Table(t)) => set(t, rest, value)?,
                        _ => return Err(format!("`{head}` has no table at {i}")),
                    }
                }
                Ok(())
            }
            _ => Err(format!("`{head}` is not a table")),
        }
    }
    set(doc, &parts, &value)
}
