"""Message classes by their type name ('sensor_msgs/msg/Image'), for raw publishers/subscribers."""

import importlib


class UnknownMessageType(LookupError):
    pass


def message_class(msgtype: str):
    try:
        package, kind, name = msgtype.split('/')
        if kind != 'msg':
            raise ValueError
        return getattr(importlib.import_module(f'{package}.msg'), name)
    except (ValueError, ImportError, AttributeError) as err:
        raise UnknownMessageType(f'message type {msgtype!r} is not installed') from err
