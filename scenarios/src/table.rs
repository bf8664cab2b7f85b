//! Result files as CSV: one serde row type per file, shared by the code that writes the file and
//! the code that reads it back. The header is the row type's field names, written even when there
//! are no rows, and checked on reading, so a file of another kind is refused by its header.

use serde::Serialize;
use serde::de::{self, DeserializeOwned, Deserializer, Visitor};
use std::path::{Path, PathBuf};

/// What went wrong with a CSV result file.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: the header is `{found}` where `{expected}` was expected", path.display())]
    Header { path: PathBuf, found: String, expected: String },
    #[error("{}: line {line}: {message}", path.display())]
    Row { path: PathBuf, line: u64, message: String },
    #[error("a row could not be written: {0}")]
    Write(#[from] csv::Error),
    #[error("{0} is not a struct of named fields, so it cannot be a CSV row")]
    NotARow(&'static str),
}

/// The CSV header of row type `R`: its serde field names, in order.
pub fn header<R: DeserializeOwned>() -> Result<&'static [&'static str], TableError> {
    let mut names = FieldNames(None);
    // The probe stops every deserialisation at its first call, so the error is expected.
    let _ = R::deserialize(&mut names);
    names.0.ok_or(TableError::NotARow(std::any::type_name::<R>()))
}

/// `rows` as CSV text: the header, then one line a row.
pub fn to_csv<R: Serialize + DeserializeOwned>(rows: &[R]) -> Result<Vec<u8>, TableError> {
    let mut writer = csv::WriterBuilder::new().has_headers(false).from_writer(Vec::new());
    writer.write_record(header::<R>()?)?;
    for row in rows {
        writer.serialize(row)?;
    }
    writer.into_inner().map_err(|e| TableError::Write(e.into_error().into()))
}

/// Writes `rows` to `path` atomically (see [`crate::write_atomically`]).
pub fn write_csv<R: Serialize + DeserializeOwned>(path: &Path, rows: &[R]) -> Result<(), TableError> {
    let bytes = to_csv(rows)?;
    crate::write_atomically(path, &bytes).map_err(|source| TableError::Io { path: path.to_owned(), source })
}

/// The rows of the CSV file at `path` with the line each came from, its header checked against
/// `R`'s fields.
pub fn read_csv<R: DeserializeOwned>(path: &Path) -> Result<Vec<(u64, R)>, TableError> {
    let mut reader = csv::Reader::from_path(path).map_err(|e| match e.into_kind() {
        csv::ErrorKind::Io(source) => TableError::Io { path: path.to_owned(), source },
        other => TableError::Row { path: path.to_owned(), line: 1, message: format!("{other:?}") },
    })?;
    let expected = header::<R>()?.join(",");
    let row_error =
        |line: u64, e: csv::Error| TableError::Row { path: path.to_owned(), line, message: row_message(&e) };
    let found = reader.headers().map_err(|e| row_error(1, e))?.iter().collect::<Vec<_>>().join(",");
    if found != expected {
        return Err(TableError::Header { path: path.to_owned(), found, expected });
    }
    let mut rows = Vec::new();
    for record in reader.records() {
        let record = record.map_err(|e| row_error(e.position().map_or(0, |p| p.line()), e))?;
        let line = record.position().map_or(0, |p| p.line());
        let row = record.deserialize(None).map_err(|e| row_error(line, e))?;
        rows.push((line, row));
    }
    Ok(rows)
}

/// A csv error without the position the caller already names.
fn row_message(error: &csv::Error) -> String {
    match error.kind() {
        csv::ErrorKind::Deserialize { err, .. } => match err.field() {
            Some(field) => format!("field {}: {}", field + 1, err.kind()),
            None => err.kind().to_string(),
        },
        csv::ErrorKind::UnequalLengths { expected_len, len, .. } => {
            format!("{len} fields where the header has {expected_len}")
        }
        _ => error.to_string(),
    }
}

/// A `bool` field written as `1` or `0`, as result files count successes; read back from either
/// form (`#[serde(with = "scenarios::zero_one")]`).
pub mod zero_one {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(value: &bool, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_u8(u8::from(*value))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<bool, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Either {
            Digit(u8),
            Bool(bool),
        }
        match Either::deserialize(deserializer)? {
            Either::Bool(b) => Ok(b),
            Either::Digit(0) => Ok(false),
            Either::Digit(1) => Ok(true),
            Either::Digit(d) => Err(serde::de::Error::custom(format!("{d} is neither 0 nor 1"))),
        }
    }
}

/// An `f64` written with four decimals (`#[serde(serialize_with = "scenarios::four_places")]`):
/// rates and interval bounds, read back as plain numbers.
pub fn four_places<S: serde::Serializer>(value: &f64, serializer: S) -> Result<S::Ok, S::Error> {
    serializer.collect_str(&format_args!("{value:.4}"))
}

/// A deserializer that records the field names a struct asks for, and nothing else.
struct FieldNames(Option<&'static [&'static str]>);

impl<'de> Deserializer<'de> for &mut FieldNames {
    type Error = de::value::Error;

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        fields: &'static [&'static str],
        _visitor: V,
    ) -> Result<V::Value, Self::Error> {
        self.0 = Some(fields);
        Err(de::Error::custom("field names read"))
    }

    fn deserialize_any<V: Visitor<'de>>(self, _visitor: V) -> Result<V::Value, Self::Error> {
        Err(de::Error::custom("not a struct"))
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf option
        unit unit_struct newtype_struct seq tuple tuple_struct map enum identifier ignored_any
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct Row {
        #[serde(with = "zero_one")]
        kept: bool,
        #[serde(serialize_with = "four_places")]
        rate: f64,
        step: u64,
        name: String,
        value: Option<f64>,
    }

    #[test]
    fn rows_round_trip_with_their_header_even_when_there_are_none() {
        assert_eq!(header::<Row>().expect("a struct"), ["kept", "rate", "step", "name", "value"]);
        assert!(matches!(header::<u32>(), Err(TableError::NotARow(_))));
        let dir = tempfile::tempdir().expect("dir");
        let path = dir.path().join("rows.csv");
        write_csv::<Row>(&path, &[]).expect("written");
        assert_eq!(std::fs::read_to_string(&path).expect("read"), "kept,rate,step,name,value\n");
        let rows = vec![
            Row { kept: true, rate: 0.25, step: 1, name: "a, quoted".into(), value: Some(0.5) },
            Row { kept: false, rate: 0.125, step: 2, name: "b".into(), value: None },
        ];
        write_csv(&path, &rows).expect("written");
        let text = std::fs::read_to_string(&path).expect("read");
        assert_eq!(text, "kept,rate,step,name,value\n1,0.2500,1,\"a, quoted\",0.5\n0,0.1250,2,b,\n");
        let read: Vec<(u64, Row)> = read_csv(&path).expect("read back");
        assert_eq!(read, vec![(2, rows[0].clone()), (3, rows[1].clone())]);
        // A bool written by serde_json reads back too; a digit other than 0 or 1 does not.
        let json: Row =
            serde_json::from_str(r#"{"kept":true,"rate":1.0,"step":3,"name":"c","value":null}"#).expect("json");
        assert!(json.kept);
        std::fs::write(&path, "kept,rate,step,name,value\n2,0.5,1,a,\n").expect("write");
        assert!(read_csv::<Row>(&path).expect_err("2 is no bool").to_string().contains("line 2"));
    }

    #[test]
    fn another_header_or_a_bad_row_is_refused_naming_the_line() {
        let dir = tempfile::tempdir().expect("dir");
        let path = dir.path().join("rows.csv");
        std::fs::write(&path, "step,label\n1,a\n").expect("write");
        let error = read_csv::<Row>(&path).expect_err("another file").to_string();
        assert!(error.contains("the header is `step,label` where `kept,rate,step,name,value` was expected"), "{error}");
        std::fs::write(&path, "kept,rate,step,name,value\n1,0.5,1,a,0.5\n1,0.5,x,b,\n").expect("write");
        let error = read_csv::<Row>(&path).expect_err("a bad row").to_string();
        assert!(error.contains("rows.csv: line 3: field 3:"), "{error}");
        std::fs::write(&path, "kept,rate,step,name,value\n1,0.5,1\n").expect("write");
        let error = read_csv::<Row>(&path).expect_err("a short row").to_string();
        assert!(error.contains("line 2: 3 fields where the header has 5"), "{error}");
        let missing = dir.path().join("none.csv");
        assert!(matches!(read_csv::<Row>(&missing), Err(TableError::Io { .. })));
    }
}
