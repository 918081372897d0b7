//! All five figures, computed from one seed.

use crate::error::Result;
use crate::table::Table;
use crate::{fig1, fig2, fig3, fig4, fig5};

/// The default seed of `lfd figures`.
pub const DEFAULT_SEED: u64 = 7;

/// The data and numbers of Figs. 1-5.
#[derive(Debug, Clone)]
pub struct Figures {
    /// Fig. 1.
    pub fig1: fig1::Fig1,
    /// Fig. 2.
    pub fig2: fig2::Fig2,
    /// Fig. 3.
    pub fig3: fig3::Fig3,
    /// Fig. 4.
    pub fig4: fig4::Fig4,
    /// Fig. 5.
    pub fig5: fig5::Fig5,
}

impl Figures {
    /// Computes every figure with its default setup; figure `i` uses the seed `seed + i - 1`.
    pub fn compute(seed: u64) -> Result<Self> {
        Ok(Self {
            fig1: fig1::compute(&fig1::Fig1Config::with_seed(seed))?,
            fig2: fig2::compute(&fig2::Fig2Config::with_seed(seed.wrapping_add(1)))?,
            fig3: fig3::compute(&fig3::Fig3Config::with_seed(seed.wrapping_add(2)))?,
            fig4: fig4::compute(&fig4::Fig4Config::with_seed(seed.wrapping_add(3)))?,
            fig5: fig5::compute(&fig5::Fig5Config::with_seed(seed.wrapping_add(4)))?,
        })
    }

    /// The five tables, in figure order.
    pub fn tables(&self) -> [Table; 5] {
        [
            self.fig1.table(),
            self.fig2.table(),
            self.fig3.table(),
            self.fig4.table(),
            self.fig5.table(),
        ]
    }
}
