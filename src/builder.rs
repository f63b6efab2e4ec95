//! `with_*` builder steps for the settings structs (`LspiConfig`, `QLearningConfig`, …).
//!
//! The settings structs are `#[non_exhaustive]`, so that adding a field is not a breaking
//! change: outside this crate they are made from `Default` and changed by these steps (or by
//! assigning a field of a mutable value), never by a struct literal:
//!
//! ```
//! use coordinated_rl::LspiConfig;
//! let config = LspiConfig::default().with_ridge(0.1).with_discount(0.9);
//! assert_eq!((config.ridge, config.discount), (0.1, Some(0.9)));
//! let mut same = LspiConfig::default();
//! same.ridge = 0.1;
//! same.discount = Some(0.9);
//! assert_eq!(same, config);
//! ```

/// Defines one `with_<field>` step per listed field: `name => field: Type` takes the field's
/// type; in the `optional` list, for a field of type `Option<Type>`, it takes anything
/// `Into<Option<Type>>` (a value or `None`).
macro_rules! builder_steps {
    ($ty:ident { $($name:ident => $field:ident : $fty:ty),* $(,)? }
     $(optional { $($oname:ident => $ofield:ident : $ofty:ty),* $(,)? })?) => {
        impl $ty {
            $(
                #[doc = concat!(
                    "This value with [`", stringify!($field), "`](", stringify!($ty), "::",
                    stringify!($field), ") set."
                )]
                #[must_use]
                pub fn $name(mut self, value: $fty) -> Self {
                    self.$field = value;
                    self
                }
            )*
            $($(
                #[doc = concat!(
                    "This value with [`", stringify!($ofield), "`](", stringify!($ty), "::",
                    stringify!($ofield), ") set to `value.into()` (a value or `None`)."
                )]
                #[must_use]
                pub fn $oname(mut self, value: impl Into<Option<$ofty>>) -> Self {
                    self.$ofield = value.into();
                    self
                }
            )*)?
        }
    };
}

pub(crate) use builder_steps;
