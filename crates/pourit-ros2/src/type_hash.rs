//! The RIHS01 type hash (REP 2011, "ROS Interface Hashing Standard" version 01), computed as
//! `rosidl_generator_type_description` does: the type's TypeDescription (its own fields and the
//! descriptions of every type it refers to, sorted by name) serialised to JSON with Python's
//! `json.dumps` separators (`", "` and `": "`) and key order (`type_name`, `fields`; `name`,
//! `type`; `type_id`, `capacity`, `string_capacity`, `nested_type_name`), then SHA-256.
//! Constants and default values are not part of the hash. Checked against rosbags'
//! `Typestore.hash_rihs01` for every type of [`crate::msg`] (tests/ros2_fixtures.rs).

use serde::Serialize;
use sha2::{Digest, Sha256};

use crate::description::MessageDescription;

#[derive(Serialize)]
struct TypeDescription<'a> {
    type_description: Individual<'a>,
    referenced_type_descriptions: Vec<Individual<'a>>,
}

#[derive(Serialize)]
struct Individual<'a> {
    type_name: &'a str,
    fields: Vec<FieldJson<'a>>,
}

#[derive(Serialize)]
struct FieldJson<'a> {
    name: &'a str,
    #[serde(rename = "type")]
    ty: FieldTypeJson<'a>,
}

#[derive(Serialize)]
struct FieldTypeJson<'a> {
    type_id: u8,
    capacity: u64,
    string_capacity: u64,
    nested_type_name: &'a str,
}

fn individual(d: &MessageDescription) -> Individual<'_> {
    Individual {
        type_name: d.type_name,
        fields: d
            .fields
            .iter()
            .map(|f| FieldJson {
                name: f.name,
                ty: FieldTypeJson {
                    type_id: f.type_id(),
                    capacity: f.capacity(),
                    string_capacity: f.string_capacity(),
                    nested_type_name: f.nested().map_or("", |n| n.type_name),
                },
            })
            .collect(),
    }
}

/// serde_json's compact output with Python's default separators: `", "` between items and
/// `": "` between a key and its value.
struct PythonFormatter;

impl serde_json::ser::Formatter for PythonFormatter {
    fn begin_array_value<W: ?Sized + std::io::Write>(&mut self, w: &mut W, first: bool) -> std::io::Result<()> {
        if first {
            Ok(())
        } else {
            w.write_all(b", ")
        }
    }

    fn begin_object_key<W: ?Sized + std::io::Write>(&mut self, w: &mut W, first: bool) -> std::io::Result<()> {
        if first {
            Ok(())
        } else {
            w.write_all(b", ")
        }
    }

    fn begin_object_value<W: ?Sized + std::io::Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        w.write_all(b": ")
    }
}

/// The JSON text that is hashed: the type's TypeDescription (type names are ASCII, so Python's
/// `ensure_ascii` escaping does not arise).
pub fn type_description_json(desc: &'static MessageDescription) -> String {
    let mut referenced: Vec<&MessageDescription> = desc.dependencies();
    referenced.sort_by(|a, b| a.type_name.cmp(b.type_name));
    let td = TypeDescription {
        type_description: individual(desc),
        referenced_type_descriptions: referenced.into_iter().map(individual).collect(),
    };
    let mut out = Vec::new();
    let mut ser = serde_json::Serializer::with_formatter(&mut out, PythonFormatter);
    // Serialising these plain structs into a Vec cannot fail.
    if td.serialize(&mut ser).is_err() {
        return String::new();
    }
    String::from_utf8(out).unwrap_or_default()
}

impl MessageDescription {
    /// The RIHS01 hash of the type ([`rihs01`], computed once).
    pub fn type_hash(&'static self) -> &'static str {
        self.hash.get_or_init(|| rihs01(self))
    }
}

/// `RIHS01_` and the lowercase hex SHA-256 of [`type_description_json`].
pub fn rihs01(desc: &'static MessageDescription) -> String {
    let digest = Sha256::digest(type_description_json(desc).as_bytes());
    let mut s = String::with_capacity(7 + 64);
    s.push_str("RIHS01_");
    for b in digest {
        s.push_str(&format!("{b:02x}"));
    }
    s
}
