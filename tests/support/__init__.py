"""What the tests share, one module per concept.

- :mod:`tests.support.timing`: the ``SKYFORM_TEST_SLOWDOWN`` factor, :func:`slow`, ``eventually``
- :mod:`tests.support.ports`: free loopback ports
- :mod:`tests.support.clocks`: hand-driven clocks
- :mod:`tests.support.shows`: show builders (skyform JSON, ``.skyc``, CSV ZIP)
- :mod:`tests.support.sitl_client`: a pymavlink GCS on a UDP socket, for the SITL
- :mod:`tests.support.arducopter`: the real ArduCopter SITL
- :mod:`tests.support.brokers`: a private Mosquitto, the embedded amqtt broker
- :mod:`tests.support.agents`: simulated agents on the real MQTT link
- :mod:`tests.support.gcs`: a GCS app behind httpx, and waiting on its fleet
- :mod:`tests.support.mqtt_frames`: MQTT packets and a transport that records them
- :mod:`tests.support.dashboard`: a live GCS served by uvicorn and a browser page on it
"""
