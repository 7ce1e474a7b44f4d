//! Range checks of named configuration values, collected into messages that name the key,
//! the value and the range it must be in.

/// Collects range problems of named values, with the value and the range in each message.
#[derive(Default)]
pub(crate) struct Problems(pub Vec<String>);

impl Problems {
    pub fn check(&mut self, key: &str, v: f32, ok: bool, range: &str) {
        if !v.is_finite() {
            self.0.push(format!("{key} must be a finite number, not {v}"));
        } else if !ok {
            self.0.push(format!("{key} must be {range}, not {v}"));
        }
    }
    /// In [0, 1] (probabilities, discounts).
    pub fn unit(&mut self, key: &str, v: f32) {
        self.check(key, v, (0.0..=1.0).contains(&v), "in [0, 1]");
    }
    /// In [0, 1).
    pub fn unit_open(&mut self, key: &str, v: f32) {
        self.check(key, v, (0.0..1.0).contains(&v), "in [0, 1)");
    }
    /// In (0, 1) (shares of a batch).
    pub fn fraction_open(&mut self, key: &str, v: f32) {
        self.check(key, v, v > 0.0 && v < 1.0, "in (0, 1)");
    }
    pub fn positive(&mut self, key: &str, v: f32) {
        self.check(key, v, v > 0.0, "positive");
    }
    pub fn non_negative(&mut self, key: &str, v: f32) {
        self.check(key, v, v >= 0.0, "at least 0");
    }
    pub fn at_least_one(&mut self, key: &str, v: u64) {
        if v == 0 {
            self.0.push(format!("{key} must be at least 1"));
        }
    }
}
