//! RTDE recipes: the controller's answer to a setup-outputs (`O`) or setup-inputs (`I`)
//! request parsed into a [`Recipe`] (recipe id, one [`VariableType`] per requested name, the
//! byte offset of each in a data package), or into a [`RecipeError`] that names the
//! offending variables: `NOT_FOUND` (the controller does not know the name) and `IN_USE`
//! (another interface, EtherNet/IP, PROFINET or Modbus, holds the input).
//!
//! A [`Recipe`] then reads values out of, and packs values into, data-package payloads
//! without allocation (fixed-capacity `heapless` storage).

use super::types::{Value, ValueError, VariableType};
use heapless::Vec;
use std::str::FromStr;

/// Most variables in one recipe of this client.
pub const MAX_VARIABLES: usize = 64;

/// Which setup a recipe answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, strum::Display)]
pub enum RecipeKind {
    #[strum(serialize = "output")]
    Output,
    #[strum(serialize = "input")]
    Input,
}

/// Why a recipe answer is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RecipeError {
    #[error(
        "RTDE {kind} recipe refused: the controller does not know {names:?} (NOT_FOUND); check the \
         names against the RTDE guide for this PolyScope version"
    )]
    NotFound { kind: RecipeKind, names: std::vec::Vec<String> },
    #[error(
        "RTDE input recipe refused: {names:?} already in use (IN_USE) by another client or by an \
         EtherNet/IP, PROFINET or Modbus adapter configured on the robot"
    )]
    InUse { names: std::vec::Vec<String> },
    #[error("RTDE {kind} recipe answer has {answered} types for {requested} requested names")]
    CountMismatch { kind: RecipeKind, requested: usize, answered: usize },
    #[error("RTDE {kind} recipe answer gives variable '{name}' the unknown type '{ty}'")]
    UnknownType { kind: RecipeKind, name: String, ty: String },
    #[error("RTDE {kind} recipe is empty")]
    Empty { kind: RecipeKind },
    #[error("RTDE {kind} recipe has {count} variables, this client holds at most {MAX_VARIABLES}")]
    TooMany { kind: RecipeKind, count: usize },
    #[error("RTDE {kind} recipe id 0 with types accepted: the controller refused the recipe")]
    ZeroId { kind: RecipeKind },
}

/// Why a data package does not fit its recipe.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DataError {
    #[error("RTDE data package for recipe {got}, expected recipe {expected}")]
    WrongRecipe { expected: u8, got: u8 },
    #[error("RTDE data package payload is {got} bytes, recipe {recipe} needs {expected}")]
    Length { recipe: u8, expected: usize, got: usize },
    #[error("RTDE recipe has no variable {index}")]
    NoSuchVariable { index: usize },
    #[error("{count} values for a recipe of {expected} variables")]
    ValueCount { expected: usize, count: usize },
    #[error(transparent)]
    Value(#[from] ValueError),
}

/// One variable of a recipe: its type and its byte offset in the payload (after the id).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    pub ty: VariableType,
    pub offset: usize,
}

/// An accepted recipe.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recipe {
    id: u8,
    fields: Vec<Field, MAX_VARIABLES>,
    payload_len: usize,
}

/// Splits a comma-separated list, ignoring one trailing comma (ur_rtde sends `a,b,c,`).
pub fn split_list(list: &str) -> impl Iterator<Item = &str> {
    list.strip_suffix(',').unwrap_or(list).split(',')
}

impl Recipe {
    /// Parses the controller's answer to a setup request of `requested` names.
    pub fn from_answer(kind: RecipeKind, requested: &[&str], recipe_id: u8, types: &str) -> Result<Self, RecipeError> {
        if requested.is_empty() {
            return Err(RecipeError::Empty { kind });
        }
        if requested.len() > MAX_VARIABLES {
            return Err(RecipeError::TooMany { kind, count: requested.len() });
        }
        let answered: std::vec::Vec<&str> = split_list(types).collect();
        let named = |marker: &str| -> std::vec::Vec<String> {
            requested.iter().zip(&answered).filter(|(_, t)| **t == marker).map(|(n, _)| n.to_string()).collect()
        };
        let not_found = named("NOT_FOUND");
        if !not_found.is_empty() {
            return Err(RecipeError::NotFound { kind, names: not_found });
        }
        let in_use = named("IN_USE");
        if !in_use.is_empty() {
            return Err(RecipeError::InUse { names: in_use });
        }
        if answered.len() != requested.len() {
            return Err(RecipeError::CountMismatch { kind, requested: requested.len(), answered: answered.len() });
        }
        let mut fields = Vec::new();
        let mut offset = 0;
        for (name, ty) in requested.iter().zip(&answered) {
            let ty = VariableType::from_str(ty).map_err(|_| RecipeError::UnknownType {
                kind,
                name: name.to_string(),
                ty: ty.to_string(),
            })?;
            // Capacity checked above: requested.len() <= MAX_VARIABLES.
            let _ = fields.push(Field { ty, offset });
            offset += ty.size();
        }
        if recipe_id == 0 {
            return Err(RecipeError::ZeroId { kind });
        }
        Ok(Self { id: recipe_id, fields, payload_len: offset })
    }

    /// A recipe from known types (the fake controller's side).
    pub fn from_types(recipe_id: u8, types: &[VariableType]) -> Result<Self, RecipeError> {
        if types.len() > MAX_VARIABLES {
            return Err(RecipeError::TooMany { kind: RecipeKind::Output, count: types.len() });
        }
        let mut fields = Vec::new();
        let mut offset = 0;
        for ty in types {
            let _ = fields.push(Field { ty: *ty, offset });
            offset += ty.size();
        }
        Ok(Self { id: recipe_id, fields, payload_len: offset })
    }

    /// The recipe id data packages carry.
    pub fn id(&self) -> u8 {
        self.id
    }
    /// The variables, in request order.
    pub fn fields(&self) -> &[Field] {
        &self.fields
    }
    /// Bytes of a data package's payload after the recipe id.
    pub fn payload_len(&self) -> usize {
        self.payload_len
    }

    /// Checks a data package against this recipe; returns the values' bytes.
    pub fn check<'a>(&self, recipe_id: u8, payload: &'a [u8]) -> Result<&'a [u8], DataError> {
        if recipe_id != self.id {
            return Err(DataError::WrongRecipe { expected: self.id, got: recipe_id });
        }
        if payload.len() != self.payload_len {
            return Err(DataError::Length { recipe: self.id, expected: self.payload_len, got: payload.len() });
        }
        Ok(payload)
    }

    /// Variable `index` of a checked payload.
    pub fn read(&self, payload: &[u8], index: usize) -> Result<Value, DataError> {
        let field = self.fields.get(index).ok_or(DataError::NoSuchVariable { index })?;
        let bytes = payload.get(field.offset..).unwrap_or(&[]);
        Ok(Value::decode(field.ty, bytes)?)
    }

    /// Packs `values` (one per variable, in order) into `out`; returns the bytes written.
    pub fn pack(&self, values: &[Value], out: &mut [u8]) -> Result<usize, DataError> {
        if values.len() != self.fields.len() {
            return Err(DataError::ValueCount { expected: self.fields.len(), count: values.len() });
        }
        for (field, value) in self.fields.iter().zip(values) {
            if value.variable_type() != field.ty {
                return Err(ValueError::WrongType { expected: field.ty, got: value.variable_type() }.into());
            }
            let slot = out.get_mut(field.offset..).unwrap_or(&mut []);
            value.encode(slot)?;
        }
        Ok(self.payload_len)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_accepted_answer_gives_types_and_offsets() {
        let r = Recipe::from_answer(
            RecipeKind::Output,
            &["timestamp", "actual_q", "robot_mode"],
            1,
            "DOUBLE,VECTOR6D,INT32",
        )
        .expect("accepted");
        assert_eq!(r.id(), 1);
        assert_eq!(r.payload_len(), 8 + 48 + 4);
        let offsets: std::vec::Vec<usize> = r.fields().iter().map(|f| f.offset).collect();
        assert_eq!(offsets, [0, 8, 56]);
        let mut payload = [0u8; 60];
        payload[..8].copy_from_slice(&[0x40, 0x09, 0x21, 0xFB, 0x54, 0x44, 0x2D, 0x18]); // pi
        payload[56..].copy_from_slice(&[0, 0, 0, 7]);
        let p = r.check(1, &payload).expect("fits");
        assert_eq!(r.read(p, 0), Ok(Value::Double(std::f64::consts::PI)));
        assert_eq!(r.read(p, 2), Ok(Value::Int32(7)));
        assert_eq!(r.read(p, 3), Err(DataError::NoSuchVariable { index: 3 }));
        assert_eq!(r.check(2, &payload), Err(DataError::WrongRecipe { expected: 1, got: 2 }));
        assert_eq!(r.check(1, &payload[..59]), Err(DataError::Length { recipe: 1, expected: 60, got: 59 }));
        let mut out = [0u8; 60];
        let values = [Value::Double(std::f64::consts::PI), Value::Vector6d([0.0; 6]), Value::Int32(7)];
        assert_eq!(r.pack(&values, &mut out), Ok(60));
        assert_eq!(out, payload);
        assert!(r.pack(&values[..2], &mut out).is_err());
        assert!(r.pack(&[Value::Int32(0), Value::Vector6d([0.0; 6]), Value::Int32(7)], &mut out).is_err());
    }

    #[test]
    fn not_found_and_in_use_name_the_variables() {
        let err = Recipe::from_answer(
            RecipeKind::Output,
            &["actual_q", "bogus", "also_bogus"],
            0,
            "VECTOR6D,NOT_FOUND,NOT_FOUND",
        )
        .expect_err("refused");
        assert_eq!(
            err,
            RecipeError::NotFound { kind: RecipeKind::Output, names: vec!["bogus".into(), "also_bogus".into()] }
        );
        assert!(err.to_string().contains("\"bogus\", \"also_bogus\""), "{err}");
        let err = Recipe::from_answer(
            RecipeKind::Input,
            &["input_int_register_0", "input_double_register_0"],
            0,
            "IN_USE,DOUBLE",
        )
        .expect_err("refused");
        assert_eq!(err, RecipeError::InUse { names: vec!["input_int_register_0".into()] });
        assert!(err.to_string().contains("IN_USE"), "{err}");
    }

    #[test]
    fn malformed_answers_are_refused() {
        let names = ["a", "b"];
        assert_eq!(
            Recipe::from_answer(RecipeKind::Output, &names, 1, "DOUBLE"),
            Err(RecipeError::CountMismatch { kind: RecipeKind::Output, requested: 2, answered: 1 })
        );
        assert_eq!(
            Recipe::from_answer(RecipeKind::Output, &names, 1, "DOUBLE,FLOAT"),
            Err(RecipeError::UnknownType { kind: RecipeKind::Output, name: "b".into(), ty: "FLOAT".into() })
        );
        assert_eq!(
            Recipe::from_answer(RecipeKind::Input, &[], 1, ""),
            Err(RecipeError::Empty { kind: RecipeKind::Input })
        );
        assert_eq!(
            Recipe::from_answer(RecipeKind::Output, &names, 0, "DOUBLE,DOUBLE"),
            Err(RecipeError::ZeroId { kind: RecipeKind::Output })
        );
        assert_eq!(split_list("a,b,").collect::<std::vec::Vec<_>>(), ["a", "b"]);
    }
}
