//! The pages of a coded capture and the code that lets each landmark say who
//! it is. Pure.
//!
//! A capture shows, while the arm stands still: the blank page; every
//! landmark; one page per bit of the landmarks' layout index (⌈log₂ N⌉ pages,
//! the landmarks whose bit is 1); a parity page (the landmarks whose index has
//! an even number of 1 bits); the blank page again. Every landmark's code (its
//! bits and the parity bit) has an odd number of 1s, so a single misread bit
//! gives an invalid code, and so does anything that is dark on no coded page
//! (a thing that came and went during "every landmark"). The blank pages are
//! the difference images' reference; that they agree is the proof that nothing
//! moved, and a thing dark on either of them is no landmark.

use protocol::layout::Layout;
use protocol::tablet::Draw;
use serde::{Deserialize, Serialize};

/// What a page of a coded capture is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PageRole {
    /// No landmark: the reference.
    Blank,
    /// Every landmark: finds them.
    All,
    /// The landmarks whose layout index has this bit set.
    Bit(u32),
    /// The landmarks whose layout index has an even number of 1 bits.
    Parity,
}

impl std::fmt::Display for PageRole {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PageRole::Blank => write!(f, "blank"),
            PageRole::All => write!(f, "all"),
            PageRole::Bit(b) => write!(f, "bit-{b}"),
            PageRole::Parity => write!(f, "parity"),
        }
    }
}

/// One page of a plan: its role and what the tablet draws.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannedPage {
    /// What it is for.
    pub role: PageRole,
    /// What the tablet draws on it.
    pub draw: Draw,
}

/// The pages of a coded capture of a layout, in the order they are shown.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Plan {
    /// The pages.
    pub pages: Vec<PlannedPage>,
    /// The layout's ids, in its order (index k has code `code(k)`).
    ids: Vec<u32>,
    /// Bits of the index, ⌈log₂ N⌉.
    bits: u32,
}

impl Plan {
    /// The plan for `layout`: blank, all, ⌈log₂ N⌉ bit pages, parity, blank.
    pub fn for_layout(layout: &Layout) -> Self {
        let ids: Vec<u32> = layout.landmarks.iter().map(|l| l.id).collect();
        let n = ids.len();
        let bits = if n <= 1 {
            0
        } else {
            usize::BITS - (n - 1).leading_zeros()
        };
        let only = |keep: &dyn Fn(usize) -> bool| {
            Draw::Only(
                ids.iter()
                    .enumerate()
                    .filter(|(k, _)| keep(*k))
                    .map(|(_, &id)| id)
                    .collect(),
            )
        };
        let mut pages = vec![
            PlannedPage {
                role: PageRole::Blank,
                draw: Draw::Blank,
            },
            PlannedPage {
                role: PageRole::All,
                draw: Draw::All,
            },
        ];
        for b in 0..bits {
            pages.push(PlannedPage {
                role: PageRole::Bit(b),
                draw: only(&|k| (k >> b) & 1 == 1),
            });
        }
        pages.push(PlannedPage {
            role: PageRole::Parity,
            draw: only(&|k| parity_bit(k)),
        });
        pages.push(PlannedPage {
            role: PageRole::Blank,
            draw: Draw::Blank,
        });
        Self { pages, ids, bits }
    }

    /// How many pages carry the code (bits and parity).
    pub fn code_pages(&self) -> usize {
        self.bits as usize + 1
    }

    /// Whether landmark index `k` is drawn on page `page`.
    pub fn drawn(&self, page: usize, k: usize) -> bool {
        match self.pages[page].role {
            PageRole::Blank => false,
            PageRole::All => true,
            PageRole::Bit(b) => (k >> b) & 1 == 1,
            PageRole::Parity => parity_bit(k),
        }
    }

    /// The layout index whose code the coded pages read as `on` (in page
    /// order: one flag per bit or parity page), if there is one.
    pub fn decode(&self, on: &[bool]) -> Option<usize> {
        let coded: Vec<usize> = (0..self.pages.len())
            .filter(|&p| matches!(self.pages[p].role, PageRole::Bit(_) | PageRole::Parity))
            .collect();
        if on.len() != coded.len() || on.iter().filter(|&&b| b).count() % 2 == 0 {
            return None;
        }
        let mut k = 0usize;
        for (&p, &bit) in coded.iter().zip(on) {
            if let PageRole::Bit(b) = self.pages[p].role
                && bit
            {
                k |= 1 << b;
            }
        }
        (k < self.ids.len()
            && coded
                .iter()
                .zip(on)
                .all(|(&p, &bit)| self.drawn(p, k) == bit))
        .then_some(k)
    }

    /// The layout's id at index `k`.
    pub fn id(&self, k: usize) -> u32 {
        self.ids[k]
    }

    /// The layout's ids in order.
    pub fn ids(&self) -> &[u32] {
        &self.ids
    }
}

/// The parity page's bit of index `k`: set when `k` has an even number of 1
/// bits, so that every code has an odd number.
fn parity_bit(k: usize) -> bool {
    k.count_ones() % 2 == 0
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::layout::GridOrder;

    #[test]
    fn the_paper_grid_needs_four_bit_pages_and_a_parity_page() {
        let plan = Plan::for_layout(&Layout::paper());
        let roles: Vec<PageRole> = plan.pages.iter().map(|p| p.role).collect();
        assert_eq!(
            roles,
            [
                PageRole::Blank,
                PageRole::All,
                PageRole::Bit(0),
                PageRole::Bit(1),
                PageRole::Bit(2),
                PageRole::Bit(3),
                PageRole::Parity,
                PageRole::Blank
            ]
        );
        assert_eq!(plan.code_pages(), 5);
        // Landmark 8 (index 8 = 0b1000) is on the bit-3 page only, and its
        // one 1 bit makes the parity bit 0.
        assert_eq!(plan.pages[5].draw, Draw::Only(vec![8]));
        assert!(!plan.drawn(6, 8));
    }

    #[test]
    fn every_code_decodes_to_its_landmark_and_no_other() {
        for n in [1usize, 2, 3, 9, 16, 35] {
            let layout = Layout::even_grid(n, 1, (10.0, 1000.0), (50.0, 50.0), GridOrder::RowMajor);
            let plan = Plan::for_layout(&layout);
            assert_eq!(
                plan.code_pages(),
                (n as f64).log2().ceil() as usize + 1,
                "{n}"
            );
            let coded: Vec<usize> = (0..plan.pages.len())
                .filter(|&p| matches!(plan.pages[p].role, PageRole::Bit(_) | PageRole::Parity))
                .collect();
            let mut seen = std::collections::BTreeSet::new();
            for k in 0..n {
                let on: Vec<bool> = coded.iter().map(|&p| plan.drawn(p, k)).collect();
                assert!(
                    on.iter().any(|&b| b),
                    "landmark {k} of {n} is on some coded page"
                );
                assert_eq!(plan.decode(&on), Some(k), "{n}: {on:?}");
                seen.insert(on.clone());
                // Any single misread bit is caught.
                for flip in 0..on.len() {
                    let mut bad = on.clone();
                    bad[flip] = !bad[flip];
                    assert_eq!(plan.decode(&bad), None, "{n}, landmark {k}, bit {flip}");
                }
            }
            assert_eq!(seen.len(), n);
            // Dark on no coded page: not a landmark.
            assert_eq!(plan.decode(&vec![false; coded.len()]), None);
        }
    }
}
