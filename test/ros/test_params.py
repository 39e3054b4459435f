"""Parameters: one declaration per schema key, bad values rejected at start-up and at run time."""

from __future__ import annotations

import pytest
import rclpy
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter

from humanoid_estimator.core.config import SCHEMA, schema_param
from humanoid_estimator.core.errors import ConfigError
from humanoid_estimator.ros.node import EstimatorNode
from humanoid_estimator.ros.params import descriptor

from .conftest import NODE_CMD


@pytest.fixture(scope='module')
def ros_context():
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)


def test_descriptors_carry_types_ranges_and_read_only():
    d = descriptor(schema_param('imu.gyro_noise'))
    assert d.type == ParameterType.PARAMETER_DOUBLE and not d.read_only
    assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == (0, 1)
    assert 'rad/s/sqrt(Hz)' in d.description
    d = descriptor(schema_param('qos.depth'))
    assert d.type == ParameterType.PARAMETER_INTEGER and d.read_only
    assert (d.integer_range[0].from_value, d.integer_range[0].to_value) == (1, 1000)
    d = descriptor(schema_param('estimator'))
    assert d.type == ParameterType.PARAMETER_STRING and 'ins, dynamics' in d.additional_constraints
    assert descriptor(schema_param('urdf')).read_only
    assert descriptor(schema_param('init.position')).type == ParameterType.PARAMETER_DOUBLE_ARRAY
    assert descriptor(schema_param('locked_joints')).type == ParameterType.PARAMETER_STRING_ARRAY


def test_node_declares_every_key_and_maps_the_config(ros_context):
    node = EstimatorNode(context=ros_context, parameter_overrides=[
        Parameter('imu.gyro_noise', value=0.003),
        Parameter('init.position', value=[1.0, 2.0, 0.5]),
        Parameter('estimator', value='dynamics')])
    try:
        for param in SCHEMA:
            assert node.has_parameter(param.name), param.name
            assert node.describe_parameter(param.name).description == param.description
        assert node.config['imu.gyro_noise'] == 0.003
        assert node.config['init.position'] == [1.0, 2.0, 0.5]
        assert node.estimator.name == 'dynamics'
    finally:
        node.destroy_node()


@pytest.mark.parametrize(('name', 'value', 'words'), [
    ('imu.gyro_noise', -1.0, 'out of range|below the minimum'),
    ('estimator', 'ukf', 'not one of'),
    ('gravity', 'strong', 'expecting type'),
    ('init.position', [0.0, 1.0], 'expected 3 elements'),
    ('contact.off_threshold', 0.5, 'must not exceed'),
])
def test_bad_start_up_value_is_rejected_naming_the_parameter(ros_context, name, value, words):
    with pytest.raises(ConfigError, match=words) as err:
        EstimatorNode(context=ros_context, parameter_overrides=[Parameter(name, value=value)])
    assert name in str(err.value)


def test_runtime_set_is_validated(ros_context):
    node = EstimatorNode(context=ros_context)
    try:
        first = node.estimator
        bad = node.set_parameters([Parameter('imu.gyro_noise', value=-0.5)])[0]
        assert not bad.successful and 'imu.gyro_noise' in bad.reason
        assert node.get_parameter('imu.gyro_noise').value == 2.0e-3
        cross = node.set_parameters([Parameter('contact.off_threshold', value=0.4)])[0]
        assert not cross.successful and 'contact.off_threshold' in cross.reason
        frozen = node.set_parameters([Parameter('urdf', value='/tmp/other.urdf')])[0]
        assert not frozen.successful and 'read-only' in frozen.reason
        wrong = node.set_parameters([Parameter('filter.nis_gate', value='high')])[0]
        assert not wrong.successful
        assert node.estimator is first               # nothing was applied
        good = node.set_parameters([Parameter('imu.gyro_noise', value=3.0e-3)])[0]
        assert good.successful
        assert node.config['imu.gyro_noise'] == 3.0e-3
        assert node.estimator is not first           # the filter was rebuilt with it
        assert node.estimator.config['imu.gyro_noise'] == 3.0e-3
        node.set_parameters([Parameter('time.stream_timeout', value=2.0)])
        assert node.monitor.timeout == 2.0
    finally:
        node.destroy_node()


@pytest.mark.parametrize(('arg', 'name'), [
    ('imu.accel_noise:=-2.0', 'imu.accel_noise'),
    ('estimator:=ukf', 'estimator'),
    ('imu.frme:=imu_link', 'imu.frme'),
])
def test_node_process_exits_with_the_reason(procs, arg, name):
    node = procs.node('-p', arg, cmd=NODE_CMD)
    status = node.wait(60)
    text = node.output()
    assert status == 2, text
    assert 'cannot start' in text and repr(name) in text
    assert 'Traceback' not in text


def test_runtime_set_over_the_middleware(procs, ros_context):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter_client import AsyncParameterClient

    node = procs.node()
    node.wait_for('ready', 60)
    client_node = rclpy.create_node('test_param_client', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(client_node)
    try:
        client = AsyncParameterClient(client_node, 'humanoid_estimator')
        assert client.wait_for_services(timeout_sec=20.0)

        def call(future):
            executor.spin_until_future_complete(future, timeout_sec=20.0)
            assert future.done()
            return future.result().results

        bad = call(client.set_parameters([Parameter('imu.gyro_noise', value=-0.5)]))[0]
        assert not bad.successful and 'imu.gyro_noise' in bad.reason
        ok = call(client.set_parameters([Parameter('imu.gyro_noise', value=0.004)]))[0]
        assert ok.successful
        values = client.get_parameters(['imu.gyro_noise'])
        executor.spin_until_future_complete(values, timeout_sec=20.0)
        assert values.result().values[0].double_value == 0.004
    finally:
        executor.shutdown()
        client_node.destroy_node()
    assert node.stop() == 0
    text = node.output()
    assert 'parameters changed (imu.gyro_noise)' in text and 'Traceback' not in text
