//! The field table of a message type: per field its name, rosidl field type id, array or
//! sequence capacity, string capacity and nested type, as `rosidl_generator_type_description`
//! describes it (type_description_interfaces/msg/FieldType). The RIHS01 hash
//! ([`crate::type_hash`]), the ros2msg schema text and the CDR decoder's layout check
//! ([`crate::cdr_codec`]) are all computed from these tables.

use std::sync::OnceLock;

/// The element type of a field (type_description_interfaces/msg/FieldType ids 1..=22).
#[derive(Debug, Clone, Copy)]
pub enum BaseType {
    /// Another message (`FIELD_TYPE_NESTED_TYPE`, id 1).
    Nested(&'static MessageDescription),
    Int8,
    Uint8,
    Int16,
    Uint16,
    Int32,
    Uint32,
    Int64,
    Uint64,
    Float32,
    Float64,
    Char,
    Bool,
    Byte,
    /// An unbounded `string`.
    String,
    /// A `string<=N`.
    BoundedString(u64),
}

impl BaseType {
    /// The rosidl field type id of the element type (before the container offset).
    pub const fn type_id(&self) -> u8 {
        match self {
            BaseType::Nested(_) => 1,
            BaseType::Int8 => 2,
            BaseType::Uint8 => 3,
            BaseType::Int16 => 4,
            BaseType::Uint16 => 5,
            BaseType::Int32 => 6,
            BaseType::Uint32 => 7,
            BaseType::Int64 => 8,
            BaseType::Uint64 => 9,
            BaseType::Float32 => 10,
            BaseType::Float64 => 11,
            BaseType::Char => 13,
            BaseType::Bool => 15,
            BaseType::Byte => 16,
            BaseType::String => 17,
            BaseType::BoundedString(_) => 21,
        }
    }

    /// The CDR size (= alignment) of a primitive element, `None` for strings and messages.
    pub const fn primitive_size(&self) -> Option<usize> {
        match self {
            BaseType::Int8 | BaseType::Uint8 | BaseType::Char | BaseType::Bool | BaseType::Byte => Some(1),
            BaseType::Int16 | BaseType::Uint16 => Some(2),
            BaseType::Int32 | BaseType::Uint32 | BaseType::Float32 => Some(4),
            BaseType::Int64 | BaseType::Uint64 | BaseType::Float64 => Some(8),
            BaseType::Nested(_) | BaseType::String | BaseType::BoundedString(_) => None,
        }
    }
}

/// How many elements a field holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Container {
    /// One element.
    Single,
    /// `T[N]`: exactly N elements (type id + 48).
    Array(u64),
    /// `T[<=N]`: up to N elements (type id + 96).
    BoundedSequence(u64),
    /// `T[]`: any number of elements (type id + 144).
    Sequence,
}

/// One field of a message.
#[derive(Debug, Clone, Copy)]
pub struct Field {
    pub name: &'static str,
    pub base: BaseType,
    pub container: Container,
}

impl Field {
    /// A single-element field.
    pub const fn one(name: &'static str, base: BaseType) -> Field {
        Field { name, base, container: Container::Single }
    }

    /// A `T[]` field.
    pub const fn seq(name: &'static str, base: BaseType) -> Field {
        Field { name, base, container: Container::Sequence }
    }

    /// A `T[N]` field.
    pub const fn array(name: &'static str, base: BaseType, n: u64) -> Field {
        Field { name, base, container: Container::Array(n) }
    }

    /// The rosidl field type id (element id plus the container's offset).
    pub const fn type_id(&self) -> u8 {
        let offset = match self.container {
            Container::Single => 0,
            Container::Array(_) => 48,
            Container::BoundedSequence(_) => 96,
            Container::Sequence => 144,
        };
        self.base.type_id() + offset
    }

    /// The array size or sequence bound (0 for single fields and unbounded sequences).
    pub const fn capacity(&self) -> u64 {
        match self.container {
            Container::Array(n) | Container::BoundedSequence(n) => n,
            Container::Single | Container::Sequence => 0,
        }
    }

    /// The bound of a `string<=N` (0 otherwise).
    pub const fn string_capacity(&self) -> u64 {
        match self.base {
            BaseType::BoundedString(n) => n,
            _ => 0,
        }
    }

    /// The nested message of the field, if its elements are messages.
    pub const fn nested(&self) -> Option<&'static MessageDescription> {
        match self.base {
            BaseType::Nested(d) => Some(d),
            _ => None,
        }
    }
}

/// The description of one message type: its name, `.msg` text and field table.
#[derive(Debug)]
pub struct MessageDescription {
    /// `pkg/msg/Type`.
    pub type_name: &'static str,
    /// The `.msg` definition (constants and fields; comments allowed).
    pub msg_text: &'static str,
    /// The fields, in order.
    pub fields: &'static [Field],
    /// The RIHS01 hash, computed once (`crate::type_hash`'s `MessageDescription::type_hash`).
    pub(crate) hash: OnceLock<String>,
}

impl MessageDescription {
    pub const fn new(type_name: &'static str, msg_text: &'static str, fields: &'static [Field]) -> Self {
        MessageDescription { type_name, msg_text, fields, hash: OnceLock::new() }
    }

    /// Every message type this one uses, directly or not, in depth-first order of first use
    /// (the order rosbags' `generate_msgdef` lists them in).
    pub fn dependencies(&'static self) -> Vec<&'static MessageDescription> {
        fn visit(d: &'static MessageDescription, out: &mut Vec<&'static MessageDescription>) {
            for f in d.fields {
                if let Some(n) = f.nested() {
                    if !out.iter().any(|o| o.type_name == n.type_name) {
                        out.push(n);
                        visit(n, out);
                    }
                }
            }
        }
        let mut out = Vec::new();
        visit(self, &mut out);
        out.retain(|d| d.type_name != self.type_name);
        out
    }

    /// The rosbag2 MCAP schema text (encoding `ros2msg`), as `ros2 bag record` and rosbags
    /// write it: the `.msg` text, then for every dependency a line of 80 `=`, a line
    /// `MSG: pkg/Type` and that type's `.msg` text.
    pub fn ros2msg_schema(&'static self) -> String {
        let mut out = String::from(self.msg_text);
        for d in self.dependencies() {
            if !out.ends_with('\n') {
                out.push('\n');
            }
            out.push_str(&"=".repeat(80));
            out.push_str("\nMSG: ");
            out.push_str(&short_type_name(d.type_name));
            out.push('\n');
            out.push_str(d.msg_text);
        }
        out
    }
}

/// `pkg/msg/Type` -> `pkg/Type` (the form of `.msg` files and schema `MSG:` lines).
pub fn short_type_name(type_name: &str) -> String {
    match type_name.split('/').collect::<Vec<_>>().as_slice() {
        [pkg, "msg", name] => format!("{pkg}/{name}"),
        _ => type_name.to_string(),
    }
}
