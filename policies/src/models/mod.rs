//! The networks and what they learn by: the ViTacT encoder and the DP baseline's CNN
//! ([`encoder`]), JIF and TCL pre-training ([`jif`], [`tcl`], their terms in [`losses`]), the
//! diffusion policy ([`diffusion`]'s noise schedule, [`unet`]'s 1D U-Net, [`policy`]), how
//! observations become its features ([`observation`]), and how training images are shifted
//! ([`augment`]).

pub mod augment;
pub mod diffusion;
pub mod encoder;
pub mod jif;
pub mod losses;
pub mod observation;
pub mod policy;
pub mod tcl;
pub mod unet;
