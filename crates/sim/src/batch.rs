//! Many independent environments of one model, stepped in parallel.
//!
//! Each environment's step reads only the shared [`Model`] and writes only its own [`Data`],
//! so the result is bitwise the same whatever the number of threads.

use std::sync::Arc;

use rayon::prelude::*;

use crate::collision::Ground;
use crate::data::Data;
use crate::forward::step;
use crate::model::Model;

/// A batch of environments sharing one model.
#[derive(Clone, Debug)]
pub struct Batch {
    /// The shared model.
    pub model: Arc<Model>,
    /// One state per environment.
    pub envs: Vec<Data>,
}

impl Batch {
    /// `n` environments at the model's reference configuration.
    pub fn new(model: Arc<Model>, n: usize) -> Batch {
        let envs = (0..n).map(|_| Data::new(&model)).collect();
        Batch { model, envs }
    }

    /// Steps every environment `substeps` times, in parallel on the current rayon pool.
    pub fn step<G: Ground + ?Sized>(&mut self, ground: &G, substeps: usize) {
        let model = &*self.model;
        // One env per task: stealing then balances envs of unequal cost (contacts) to the
        // end. Rayon's adaptive split, unless work is stolen, leaves pieces of about a quarter
        // of the batch on two threads, and one of costly envs can keep a thread busy alone.
        self.envs.par_iter_mut().with_max_len(1).for_each(|d| {
            for _ in 0..substeps {
                step(model, d, ground);
            }
        });
    }
}
