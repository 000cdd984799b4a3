//! Bag options for tests: `BagOptions` is `#[non_exhaustive]`, so tests start from the
//! defaults and set what they need.

use conegrid::io::bag::BagOptions;

/// The default options with `set` applied.
pub fn bag_options(set: impl FnOnce(&mut BagOptions)) -> BagOptions {
    let mut options = BagOptions::default();
    set(&mut options);
    options
}
