"""salsa's test kit: what the tests, benchmarks and demo need and the product does not.

- `scandgen`: SCAND-format ROS1 bags of a world with known geometry (`python -m salsa_testkit.scandgen`).
- `label_reference`: an independent implementation of the labelling semantics (rosbags + numpy).
- `faulty_worker`: a real worker that hangs, garbles or repeats its answers on purpose.
- `people`: the vtest.avi person bank the tests and the demo use.
"""
