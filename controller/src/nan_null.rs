//! Reading back the floats that JSON cannot hold: serde_json writes a non-finite `f64` (a
//! stage with no samples, an unmeasured time) as `null`; these read `null` as NaN, so a
//! report this binary wrote always reads back (`#[serde(deserialize_with = …)]`).

use serde::{Deserialize, Deserializer};

/// NaN, for `#[serde(default = …)]`: a field older files do not have.
pub fn nan() -> f64 {
    f64::NAN
}

/// `null` → NaN.
pub fn f64<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// An optional array whose elements may be `null` (→ NaN).
pub fn opt_array<'de, D: Deserializer<'de>, const N: usize>(d: D) -> Result<Option<[f64; N]>, D::Error> {
    let v: Option<Vec<Option<f64>>> = Option::deserialize(d)?;
    v.map(|items| {
        let n = items.len();
        <[Option<f64>; N]>::try_from(items)
            .map(|a| a.map(|x| x.unwrap_or(f64::NAN)))
            .map_err(|_| serde::de::Error::invalid_length(n, &"one value per stage"))
    })
    .transpose()
}

#[cfg(test)]
mod tests {
    #[derive(serde::Deserialize)]
    struct T {
        #[serde(deserialize_with = "super::f64")]
        x: f64,
        #[serde(deserialize_with = "super::opt_array")]
        a: Option<[f64; 2]>,
    }

    #[test]
    fn null_reads_as_nan_and_lengths_are_checked() {
        let t: T = serde_json::from_str(r#"{"x": null, "a": [1.5, null]}"#).unwrap();
        assert!(t.x.is_nan() && t.a.unwrap()[0] == 1.5 && t.a.unwrap()[1].is_nan());
        let t: T = serde_json::from_str(r#"{"x": 2.0, "a": null}"#).unwrap();
        assert!(t.x == 2.0 && t.a.is_none());
        assert!(serde_json::from_str::<T>(r#"{"x": 2.0, "a": [1.0]}"#).is_err());
        assert!(serde_json::from_str::<T>(r#"{"x": "fast", "a": null}"#).is_err());
    }
}
