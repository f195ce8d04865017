//! Records declared once. A record's declaration (a `ros1_records!` block) is the struct, its
//! ros1msg encoding and decoding, its schema text and the field list other generators read:
//! the Python extension derives its dict conversion and `_codec.pyi`'s TypedDicts from the
//! same tokens (`work_records!` hands them to any macro), so a field added to a declaration
//! is added everywhere, and a test fails where the written schemas (SPEC.md's appendix, the
//! stubs) have not followed.
//!
//! A field's type says how it is encoded ([`Ros1Field`]); a field's doc comment is its
//! comment in the schema. Invariants a decoder must refuse (two arrays of one length, a
//! status in range) are each record's [`Invariants`].

use crate::{Ros1Reader, Ros1Writer, SchemaError, SchemaResult};

/// A message type a schema uses, written as its `MSG:` section.
#[derive(Debug, Clone, Copy)]
pub struct Nested {
    pub name: &'static str,
    pub definition: fn() -> String,
}

/// A type that can be a field of a ros1msg record.
pub trait Ros1Field: Sized {
    /// The field's type as a schema writes it (`uint32`, `salsa_msgs/Waypoint[8]`).
    fn ros_type() -> String;
    /// The fewest bytes an encoded value takes: bounds what a corrupt array length may ask.
    fn min_size() -> usize;
    fn write(&self, w: &mut Ros1Writer);
    fn read(r: &mut Ros1Reader<'_>, field: &'static str) -> SchemaResult<Self>;
    /// The message types this one is or uses, each before the types it uses (depth first).
    fn nested(_out: &mut Vec<Nested>) {}
    /// Many values one after another (`uint8[]` overrides it to copy bytes at once).
    fn write_all(values: &[Self], w: &mut Ros1Writer) {
        for v in values {
            v.write(w);
        }
    }
    fn read_n(r: &mut Ros1Reader<'_>, n: usize, field: &'static str) -> SchemaResult<Vec<Self>> {
        (0..n).map(|_| Self::read(r, field)).collect()
    }
}

/// What a decoded record must satisfy beyond its bytes; checked on decoding and by every
/// other constructor from outside data (the Python conversion).
pub trait Invariants {
    fn check(&self) -> SchemaResult<()> {
        Ok(())
    }
}

/// A record that is a message of its own: its name, its full schema text, and its encoding.
pub trait Message: Ros1Field + Invariants {
    const NAME: &'static str;
    /// The schema's own lines (constants, fields), without its header or nested types.
    fn definition() -> String;
    /// The schema as written into MCAP files and SPEC.md: the header comment, the
    /// definition, then each nested type's `MSG:` section.
    fn schema() -> String;
}

macro_rules! primitive {
    ($($t:ty => $ros:literal, $size:literal, $write:ident, $read:ident;)*) => {$(
        impl Ros1Field for $t {
            fn ros_type() -> String {
                $ros.to_owned()
            }
            fn min_size() -> usize {
                $size
            }
            fn write(&self, w: &mut Ros1Writer) {
                w.$write(*self);
            }
            fn read(r: &mut Ros1Reader<'_>, field: &'static str) -> SchemaResult<Self> {
                r.$read(field)
            }
            // At once, not a bounds check a value: a frame's obstacles are thousands of
            // float32s, and the orchestrator decodes them for every work item.
            fn read_n(r: &mut Ros1Reader<'_>, n: usize, field: &'static str) -> SchemaResult<Vec<Self>> {
                let bytes = r.take(n * $size, field)?;
                Ok(bytes.chunks_exact($size).map(|b| <$t>::from_le_bytes(b.try_into().expect("chunks of the type's size"))).collect())
            }
            fn write_all(values: &[Self], w: &mut Ros1Writer) {
                w.buf.reserve(values.len() * $size);
                for v in values {
                    w.buf.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
    )*};
}

primitive! {
    i8 => "int8", 1, i8, i8;
    u32 => "uint32", 4, u32, u32;
    i64 => "int64", 8, i64, i64;
    u64 => "uint64", 8, u64, u64;
    f32 => "float32", 4, f32, f32;
    f64 => "float64", 8, f64, f64;
}

impl Ros1Field for u8 {
    fn ros_type() -> String {
        "uint8".to_owned()
    }
    fn min_size() -> usize {
        1
    }
    fn write(&self, w: &mut Ros1Writer) {
        w.u8(*self);
    }
    fn read(r: &mut Ros1Reader<'_>, field: &'static str) -> SchemaResult<Self> {
        r.u8(field)
    }
    fn write_all(values: &[Self], w: &mut Ros1Writer) {
        w.buf.extend_from_slice(values);
    }
    fn read_n(r: &mut Ros1Reader<'_>, n: usize, field: &'static str) -> SchemaResult<Vec<Self>> {
        Ok(r.take(n, field)?.to_vec())
    }
}

impl Ros1Field for bool {
    fn ros_type() -> String {
        "bool".to_owned()
    }
    fn min_size() -> usize {
        1
    }
    fn write(&self, w: &mut Ros1Writer) {
        w.u8(*self as u8);
    }
    fn read(r: &mut Ros1Reader<'_>, field: &'static str) -> SchemaResult<Self> {
        Ok(r.u8(field)? != 0)
    }
}

impl Ros1Field for String {
    fn ros_type() -> String {
        "string".to_owned()
    }
    fn min_size() -> usize {
        4
    }
    fn write(&self, w: &mut Ros1Writer) {
        w.string(self);
    }
    fn read(r: &mut Ros1Reader<'_>, field: &'static str) -> SchemaResult<Self> {
        Ok(r.string(field)?.to_owned())
    }
}

/// A variable-length array: its length, then the values.
impl<T: Ros1Field> Ros1Field for Vec<T> {
    fn ros_type() -> String {
        format!("{}[]", T::ros_type())
    }
    fn min_size() -> usize {
        4
    }
    fn write(&self, w: &mut Ros1Writer) {
        w.u32(self.len() as u32);
        T::write_all(self, w);
    }
    fn read(r: &mut Ros1Reader<'_>, field: &'static str) -> SchemaResult<Self> {
        let n = r.array_len(field, T::min_size())?;
        T::read_n(r, n, field)
    }
    fn nested(out: &mut Vec<Nested>) {
        T::nested(out);
    }
}

/// A fixed-length array: the values, no length.
impl<T: Ros1Field, const N: usize> Ros1Field for [T; N] {
    fn ros_type() -> String {
        format!("{}[{N}]", T::ros_type())
    }
    fn min_size() -> usize {
        N * T::min_size()
    }
    fn write(&self, w: &mut Ros1Writer) {
        T::write_all(self, w);
    }
    fn read(r: &mut Ros1Reader<'_>, field: &'static str) -> SchemaResult<Self> {
        let values = T::read_n(r, N, field)?;
        values.try_into().map_err(|v: Vec<T>| SchemaError::BadLength { context: r.context(), field, expected: N, found: v.len() })
    }
    fn nested(out: &mut Vec<Nested>) {
        T::nested(out);
    }
}

/// A value a record may lack. ros1msg has no optional type, so it is stored as an array of
/// none or of the value's elements (`float64[] ground`: empty, or x and y), which every
/// ros1msg reader shows as what it is; a decoder refuses any other length.
pub trait Ros1Optional: Ros1Field {
    /// The type of the stored array's elements.
    fn element_type() -> String;
    /// How many elements a present value is.
    const ELEMENTS: usize;
}

macro_rules! optional_scalar {
    ($($t:ty),*) => {$(
        impl Ros1Optional for $t {
            fn element_type() -> String {
                <$t>::ros_type()
            }
            const ELEMENTS: usize = 1;
        }
    )*};
}

optional_scalar!(f64, bool, String);

impl<T: Ros1Field, const N: usize> Ros1Optional for [T; N] {
    fn element_type() -> String {
        T::ros_type()
    }
    const ELEMENTS: usize = N;
}

impl<T: Ros1Optional> Ros1Field for Option<T> {
    fn ros_type() -> String {
        format!("{}[]", T::element_type())
    }
    fn min_size() -> usize {
        4
    }
    fn write(&self, w: &mut Ros1Writer) {
        match self {
            Some(v) => {
                w.u32(T::ELEMENTS as u32);
                v.write(w);
            }
            None => w.u32(0),
        }
    }
    fn read(r: &mut Ros1Reader<'_>, field: &'static str) -> SchemaResult<Self> {
        match r.u32(field)? as usize {
            0 => Ok(None),
            n if n == T::ELEMENTS => T::read(r, field).map(Some),
            found => Err(SchemaError::BadLength { context: r.context(), field, expected: T::ELEMENTS, found }),
        }
    }
}

/// A field's stored name: its Rust name without the `r#` a keyword needs (`r#box` is `box`).
pub const fn wire_name(rust_name: &'static str) -> &'static str {
    match rust_name.as_bytes() {
        [b'r', b'#', rest @ ..] => match core::str::from_utf8(rest) {
            Ok(name) => name,
            Err(_) => rust_name,
        },
        _ => rust_name,
    }
}

/// `out` with `nested` appended unless a type of its name is there already.
pub fn push_nested(out: &mut Vec<Nested>, nested: Nested) {
    if !out.iter().any(|n| n.name == nested.name) {
        out.push(nested);
    }
}

/// One line of a schema: `type name`, and its comment from `align` on.
pub fn schema_line(declaration: &str, comment: &str, align: usize) -> String {
    let comment = comment.trim();
    if comment.is_empty() {
        return format!("{declaration}\n");
    }
    let pad = align.saturating_sub(declaration.len()).max(1);
    format!("{declaration}{:pad$}# {comment}\n", "")
}

/// A doc comment's lines as one comment.
pub fn doc_text(lines: &[&str]) -> String {
    lines.iter().map(|l| l.trim()).collect::<Vec<_>>().join(" ")
}

/// A field of a record stored in versions (`pairs.mcap`'s `PairRecord`): what a record of an
/// older format, which did not have the field, reads it as, and how JSON shows it.
pub trait Stored: Ros1Field + Default + serde::Serialize {
    /// The default; NaN for a measure (unknown, not zero: `f64` says so).
    fn unknown() -> Self {
        Self::default()
    }
    /// Its serde form; an unknown measure is null (JSON has no NaN).
    fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }
}

impl Stored for u32 {}
impl Stored for i64 {}
impl Stored for u64 {}
impl Stored for bool {}
impl Stored for String {}
impl Stored for Vec<String> {}
impl Stored for Vec<f64> {}
impl Stored for Vec<u8> {}
impl Stored for f64 {
    fn unknown() -> Self {
        f64::NAN
    }
}

/// Sees a record's fields in declaration order, each under its stored name with its doc
/// comment's lines: what a record declared `visitable` offers (`visit_fields`), so that code
/// storing it field by field follows the declaration without naming each field.
pub trait FieldVisitor {
    fn field<T: Stored>(&mut self, name: &'static str, doc: &'static [&'static str], value: &T);
}

/// The same, changing each field (`visit_fields_mut`); an error stops the visit.
pub trait FieldVisitorMut {
    fn field<T: Stored>(&mut self, name: &'static str, value: &mut T) -> SchemaResult<()>;
}

/// `visit_fields` and `visit_fields_mut` for a record declared `visitable`; nothing otherwise.
#[doc(hidden)]
#[macro_export]
macro_rules! record_visitor {
    ([] $($rest:tt)*) => {};
    ([visitable] $name:ident { $([$($doc:literal),*] $field:ident)* }) => {
        impl $name {
            /// Each field in declaration order (`record::FieldVisitor`).
            pub fn visit_fields(&self, v: &mut impl $crate::record::FieldVisitor) {
                $(v.field($crate::record::wire_name(stringify!($field)), &[$($doc),*], &self.$field);)*
            }

            /// Each field in declaration order, changed by `v` (`record::FieldVisitorMut`).
            pub fn visit_fields_mut(&mut self, v: &mut impl $crate::record::FieldVisitorMut) -> $crate::SchemaResult<()> {
                $(v.field($crate::record::wire_name(stringify!($field)), &mut self.$field)?;)*
                Ok(())
            }
        }
    };
}

/// Full schema text: a header of comment lines, the definition, the nested types.
pub fn schema_text(header: &[&str], definition: &str, nested: &[Nested]) -> String {
    let mut s: String = header.iter().map(|l| format!("#{}\n", l.trim_end())).collect();
    s.push_str(definition);
    for n in nested {
        s.push_str("================================================================================\n");
        s.push_str(&format!("MSG: {}\n", n.name));
        s.push_str(&(n.definition)());
    }
    s
}

/// How a field is stored where its type's own encoding is not the one the format fixed: a
/// declaration's `field: Type as Codec` (frames.mcap's unknowns are sentinels such as NaN or
/// -1, fixed since 1.0). A field without one is stored as its type says ([`Direct`]).
pub trait Codec<T> {
    fn ros_type() -> String;
    fn min_size() -> usize;
    fn write(value: &T, w: &mut Ros1Writer);
    fn read(r: &mut Ros1Reader<'_>, field: &'static str) -> SchemaResult<T>;
    fn nested(_out: &mut Vec<Nested>) {}
}

/// A field stored as its type's [`Ros1Field`] encoding.
pub struct Direct;

impl<T: Ros1Field> Codec<T> for Direct {
    fn ros_type() -> String {
        T::ros_type()
    }
    fn min_size() -> usize {
        T::min_size()
    }
    fn write(value: &T, w: &mut Ros1Writer) {
        value.write(w)
    }
    fn read(r: &mut Ros1Reader<'_>, field: &'static str) -> SchemaResult<T> {
        T::read(r, field)
    }
    fn nested(out: &mut Vec<Nested>) {
        T::nested(out)
    }
}

/// A declared field's codec: the one it names, or [`Direct`].
#[doc(hidden)]
#[macro_export]
macro_rules! codec_of {
    ($ty:ty) => {
        $crate::record::Direct
    };
    ($ty:ty, $codec:ty) => {
        $codec
    };
}

/// Declares records: each is a struct (Debug, Clone, PartialEq, Default) whose fields are
/// ros1msg fields in order, a [`Message`] with its schema, and `encode`/`decode`. The form:
///
/// ```text
/// /// Header comment of the schema.
/// #[derive(Copy)]                 // optional, beyond those four
/// message Name ("salsa_msgs/Name", align 34) {   // `align 34, visitable`: with a field visitor
///     @const "uint8 STATUS_X=0" # "comment";
///     /// the field's comment
///     field: Type,
///     other: Option<f64> as NanIsNone,   // stored by a `Codec` other than its type's own
/// }
/// ```
#[macro_export]
macro_rules! ros1_records {
    ($(
        $(#[doc = $doc:literal])*
        $(#[derive($($derive:ident),*)])?
        message $name:ident ($ros_name:literal, align $align:literal $(, $visitable:ident)?) {
            $(@const $const_line:literal $(# $const_comment:literal)?;)*
            $(
                $(#[doc = $field_doc:literal])*
                $field:ident : $ty:ty $(as $codec:ty)?,
            )*
        }
    )*) => {$(
        $crate::record_visitor! { [$($visitable)?] $name { $([$($field_doc),*] $field)* } }

        $(#[doc = $doc])*
        #[derive(Debug, Clone, PartialEq, Default $($(, $derive)*)?)]
        pub struct $name {
            $(
                $(#[doc = $field_doc])*
                pub $field: $ty,
            )*
        }

        #[allow(dead_code)]
        impl $name {
            /// The field names in their order on the wire.
            pub const FIELDS: &'static [&'static str] = &[$($crate::record::wire_name(stringify!($field))),*];

            pub fn encode(&self) -> Vec<u8> {
                let mut w = $crate::Ros1Writer::with_capacity(256);
                $crate::record::Ros1Field::write(self, &mut w);
                w.into_inner()
            }

            pub fn decode(data: &[u8]) -> $crate::SchemaResult<Self> {
                let mut r = $crate::Ros1Reader::new(data, $ros_name);
                let v = <Self as $crate::record::Ros1Field>::read(&mut r, $ros_name)?;
                r.finish()?;
                Ok(v)
            }
        }

        impl $crate::record::Ros1Field for $name {
            fn ros_type() -> String {
                $ros_name.to_owned()
            }
            fn min_size() -> usize {
                0 $(+ <$crate::codec_of!($ty $(, $codec)?) as $crate::record::Codec<$ty>>::min_size())*
            }
            fn write(&self, _w: &mut $crate::Ros1Writer) {
                $(<$crate::codec_of!($ty $(, $codec)?) as $crate::record::Codec<$ty>>::write(&self.$field, _w);)*
            }
            fn read(_r: &mut $crate::Ros1Reader<'_>, _field: &'static str) -> $crate::SchemaResult<Self> {
                let v = Self { $($field: <$crate::codec_of!($ty $(, $codec)?) as $crate::record::Codec<$ty>>::read(_r, $crate::record::wire_name(stringify!($field)))?,)* };
                $crate::record::Invariants::check(&v)?;
                Ok(v)
            }
            fn nested(out: &mut Vec<$crate::record::Nested>) {
                $crate::record::push_nested(out, $crate::record::Nested { name: $ros_name, definition: <Self as $crate::record::Message>::definition });
                $(<$crate::codec_of!($ty $(, $codec)?) as $crate::record::Codec<$ty>>::nested(out);)*
            }
        }

        impl $crate::record::Message for $name {
            const NAME: &'static str = $ros_name;
            fn definition() -> String {
                let mut s = String::new();
                $(s.push_str(&$crate::record::schema_line($const_line, concat!("", $($const_comment)?), $align));)*
                $(
                    let declaration = format!("{} {}", <$crate::codec_of!($ty $(, $codec)?) as $crate::record::Codec<$ty>>::ros_type(), $crate::record::wire_name(stringify!($field)));
                    s.push_str(&$crate::record::schema_line(&declaration, &$crate::record::doc_text(&[$($field_doc),*]), $align));
                )*
                s
            }
            fn schema() -> String {
                let mut nested = Vec::new();
                $(<$crate::codec_of!($ty $(, $codec)?) as $crate::record::Codec<$ty>>::nested(&mut nested);)*
                $crate::record::schema_text(&[$($doc),*], &<Self as $crate::record::Message>::definition(), &nested)
            }
        }
    )*};
}

#[cfg(test)]
mod tests {
    use super::*;

    crate::ros1_records! {
        /// A test record.
        message Inner ("test/Inner", align 20) {
            /// metres
            x: f64,
            flag: bool,
        }
        message Maybe ("test/Maybe", align 20) {
            r#box: Option<[f64; 2]>,
            name: Option<String>,
            seen: Option<bool>,
        }
        message Outer ("test/Outer", align 20) {
            @const "uint8 A=1" # "the first";
            id: String,
            inner: [Inner; 2],
            many: Vec<Inner>,
            data: Vec<u8>,
        }
    }
    impl Invariants for Inner {}
    impl Invariants for Maybe {}
    impl Invariants for Outer {
        fn check(&self) -> SchemaResult<()> {
            if self.id == "bad" {
                return Err(SchemaError::BadValue { context: "test/Outer", field: "id", value: self.id.clone(), expected: "not bad" });
            }
            Ok(())
        }
    }

    #[test]
    fn a_declaration_gives_encoding_schema_and_checks() {
        let o =
            Outer { id: "a".into(), inner: [Inner { x: 1.5, flag: true }, Inner::default()], many: vec![Inner { x: -2.0, flag: false }], data: vec![1, 2, 3] };
        let bytes = o.encode();
        // 4+1 (id), 2 * 9 (inner), 4 + 9 (many), 4 + 3 (data)
        assert_eq!(bytes.len(), 5 + 18 + 13 + 7);
        assert_eq!(Outer::decode(&bytes).unwrap(), o);
        assert!(Outer::decode(&bytes[..bytes.len() - 1]).is_err());
        let bad = Outer { id: "bad".into(), ..o };
        assert!(Outer::decode(&bad.encode()).unwrap_err().to_string().contains("not bad"));
        assert_eq!(
            Outer::schema(),
            "uint8 A=1           # the first\nstring id\ntest/Inner[2] inner\ntest/Inner[] many\nuint8[] data\n\
             ================================================================================\nMSG: test/Inner\n\
             float64 x           # metres\nbool flag\n"
        );
        assert_eq!(Inner::schema(), "# A test record.\nfloat64 x           # metres\nbool flag\n");
        assert_eq!(Outer::FIELDS, ["id", "inner", "many", "data"]);
    }

    #[test]
    fn an_optional_value_is_an_array_of_none_or_its_elements() {
        assert_eq!(Maybe::schema(), "float64[] box\nstring[] name\nbool[] seen\n");
        assert_eq!(Maybe::FIELDS, ["box", "name", "seen"]);
        let some = Maybe { r#box: Some([1.0, 2.0]), name: Some("a".into()), seen: Some(false) };
        let bytes = some.encode();
        assert_eq!(bytes.len(), 4 + 16 + 4 + 5 + 4 + 1);
        assert_eq!(Maybe::decode(&bytes).unwrap(), some);
        let none = Maybe::default();
        assert_eq!(none.encode(), [0u8; 12]);
        assert_eq!(Maybe::decode(&none.encode()).unwrap(), none);
        // A box of one value is neither none nor a box.
        let mut w = Ros1Writer::new();
        w.u32(1);
        w.f64(1.0);
        w.u32(0);
        w.u32(0);
        let err = Maybe::decode(&w.into_inner()).unwrap_err().to_string();
        assert!(err.contains("`box`") && err.contains('2'), "{err}");
    }

    #[test]
    fn a_corrupt_array_length_is_refused_before_allocating() {
        let mut w = Ros1Writer::new();
        w.string("a");
        for _ in 0..2 {
            w.f64(0.0);
            w.u8(0);
        }
        w.u32(u32::MAX);
        let err = Outer::decode(&w.into_inner()).unwrap_err();
        assert!(err.to_string().contains("`many`"), "{err}");
    }
}
