//! The two priors HRMapNet consumes at a pose, computed from any tile source into buffers
//! reused from frame to frame: the raw local values and their thresholded local map
//! `[3, 200, 100]` (BEV feature aggregation), and the query prior at 0.6 m (query
//! initialization).

use crate::{
    retrieve_local_into, CoreError, LocalRaster, LocalValues, PolicyParams, Pose2, QueryPrior,
    TileSource, QUERY_CELLS,
};

/// The priors of one frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Priors {
    /// Raw map values at the pose (for soft priors), `[3, 200, 100]`.
    pub values: LocalValues,
    /// `values > S_th` as 0/1, `[3, 200, 100]`: the feature-aggregation prior.
    pub local: LocalRaster,
    /// The query-initialization prior.
    pub query: QueryPrior,
}

impl Priors {
    /// Empty priors with room for `query_capacity` query cells (5,000 = the contract's K).
    pub fn new(query_capacity: usize) -> Result<Self, CoreError> {
        Ok(Self {
            values: LocalValues::filled(0),
            local: LocalRaster::zeros(),
            query: QueryPrior::new(query_capacity)?,
        })
    }

    /// Recomputes the priors at `pose` from `source` with the map's parameters (absent tiles
    /// read as `params.initial`; a pixel is a prior when its value exceeds `params.s_th`).
    pub fn compute<S: TileSource + ?Sized>(
        &mut self,
        source: &S,
        pose: &Pose2,
        params: &PolicyParams,
    ) {
        retrieve_local_into(source, pose, params.initial, &mut self.values);
        self.values.threshold_into(params.s_th, &mut self.local);
        self.query.update(&self.local);
    }
}

impl Default for Priors {
    fn default() -> Self {
        Self::new(QUERY_CELLS).expect("the default capacity is valid")
    }
}
