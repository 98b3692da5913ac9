"""pedcast training toolkit: data, models under the ONNX contract v1, training, export, parity, evaluation."""
