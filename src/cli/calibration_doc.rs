//! The calibration file as an editable TOML document, for the `calibrate`
//! commands that rewrite part of it: comments, order and layout stay (`toml_edit`).

use std::path::Path;

use anyhow::Context;
use toml_edit::{DocumentMut, Item, Table};

/// The calibration file as an editable document: rewriting it keeps its
/// comments, order and layout (`toml_edit`).
pub(super) fn read_doc(path: &Path) -> anyhow::Result<DocumentMut> {
    if !path.exists() {
        return Ok(DocumentMut::new());
    }
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    text.parse::<DocumentMut>()
        .with_context(|| format!("{} is not valid TOML", path.display()))
}

pub(super) fn write_doc(path: &Path, doc: &DocumentMut) -> anyhow::Result<()> {
    std::fs::write(path, doc.to_string()).with_context(|| format!("cannot write {}", path.display()))
}

/// The `[name]` table of `doc`, made if missing (or if `name` was not a table).
pub(super) fn section<'a>(doc: &'a mut DocumentMut, name: &str) -> &'a mut Table {
    if !doc.get(name).is_some_and(Item::is_table) {
        doc.insert(name, Item::Table(Table::new()));
    }
    match doc.get_mut(name).and_then(Item::as_table_mut) {
        Some(t) => t,
        None => unreachable!("just made a table"),
    }
}
