"""uaman_tools: configs, the offline simulator, metrics, figures and the uaman command."""
