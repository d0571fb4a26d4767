"""mbabench: a benchmark harness for Motion Before Action (MBA) on Adroit, DexArt and MetaWorld.

Data flows one way: suites -> demos -> policies -> train/evaluate -> sweep -> report.
"""

__version__ = "0.1.0"
