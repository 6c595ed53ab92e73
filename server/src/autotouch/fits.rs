//! The run's fits of the pen tip and the screen, at the edge: each on a
//! blocking thread (CPU work the tablet's and the arm's watchers must not
//! wait for), from the prior and from the previous estimate; the touches a
//! fit leaves out are told once, by their numbers in the run.

use super::estimate::{self, ContactSample, Estimate, Prior};

/// The fits of one run.
#[derive(Debug)]
pub struct Fitter {
    prior: Prior,
    last: Option<Estimate>,
    /// The touch number of each sample, in order (0: the operator's manual
    /// touch).
    pub numbers: Vec<usize>,
    reported: Vec<usize>,
}

impl Fitter {
    /// No fit yet, no sample.
    pub fn new(prior: Prior) -> Self {
        Self {
            prior,
            last: None,
            numbers: Vec::new(),
            reported: Vec::new(),
        }
    }

    /// Fits `samples`; each touch newly left out goes to `on_dropped` (its
    /// number, its misfit in mm), whose error ends the fit.
    ///
    /// # Errors
    /// `on_dropped`'s.
    pub async fn fit(
        &mut self,
        samples: &[ContactSample],
        mut on_dropped: impl FnMut(usize, f64) -> Result<(), String>,
    ) -> Result<Estimate, String> {
        let (prior, owned, last) = (self.prior, samples.to_vec(), self.last.take());
        let e = match tokio::task::spawn_blocking(move || {
            estimate::fit_from(&prior, &owned, last.as_ref())
        })
        .await
        {
            Ok(e) => e,
            Err(e) => std::panic::resume_unwind(e.into_panic()),
        };
        self.last = Some(e.clone());
        for d in &e.dropped {
            let n = self.number(d.index);
            if !self.reported.contains(&n) {
                self.reported.push(n);
                on_dropped(n, d.misfit_mm)?;
            }
        }
        Ok(e)
    }

    /// The touch numbers `e` leaves out.
    pub fn dropped(&self, e: &Estimate) -> Vec<usize> {
        e.dropped.iter().map(|d| self.number(d.index)).collect()
    }

    fn number(&self, index: usize) -> usize {
        self.numbers.get(index).copied().unwrap_or(0)
    }
}
