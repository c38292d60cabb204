"""White-box estimators (thesis sec. 4.3): payload mass from hover thrust, cable length from the swing."""
