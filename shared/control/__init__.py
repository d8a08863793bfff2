"""Control core: SMDO (super-twisting) + DSC formation law and baselines. Pure numpy."""
