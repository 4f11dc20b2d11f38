"""The paper's studies as configs, trained model artifacts and reproducible analysis."""
